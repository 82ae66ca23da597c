"""Exception hierarchy of the base layer.

Raised at start-up or on bad input only (a model that cannot be loaded, a configuration file
or value that is invalid); inside the 2 ms cycle the base returns typed statuses instead.
"""


class SasBaseError(Exception):
    """Base class of every error raised by ``sas_base``."""


class ModelError(SasBaseError):
    """The robot model (URDF) cannot be loaded or has an unexpected structure."""


class ParameterError(SasBaseError, ValueError):
    """A parameter is out of its allowed range."""


class ConfigError(SasBaseError):
    """A configuration file or value is invalid (one-line message naming file and key)."""
