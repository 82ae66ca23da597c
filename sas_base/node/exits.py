"""A node's exit codes, and the one error its start-up raises (one line, exit code 2)."""

from __future__ import annotations

from sas_base.errors import SasBaseError

EXIT_OK, EXIT_BAD_INPUT, EXIT_VIOLATION, EXIT_STACK_FAILURE = 0, 2, 3, 4


class NodeError(SasBaseError):
    """A start-up error of a node (one-line message; exit code 2)."""
