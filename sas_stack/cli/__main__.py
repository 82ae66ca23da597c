"""``python -m sas_stack.cli``."""

from sas_stack.cli import entry

entry()
