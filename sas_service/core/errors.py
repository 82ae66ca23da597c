"""Exception hierarchy of the SAS core.

Exceptions are raised at start-up or on programmer error only; inside the 2 ms cycle
every block returns a typed status instead. The robot model's errors are the base layer's
(``sas_base.errors``).
"""


class SasError(Exception):
    """Base class of every error raised by ``sas_service``."""


class ParameterError(SasError, ValueError):
    """A parameter is out of its allowed range."""
