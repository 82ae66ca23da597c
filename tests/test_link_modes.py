"""Every link mode of the SAS service implements the Link protocol (sas_service.shell.link)."""

import inspect

import pytest

from sas_service.shell.lead_link import LeadLink
from sas_service.shell.link import Link
from sas_service.shell.sync_link import SyncLink

METHODS = [n for n, _ in inspect.getmembers(Link, inspect.isfunction) if not n.startswith("_")]


def test_the_protocol_names_what_the_service_calls():
    source = inspect.getsource(__import__("sas_service.shell.service", fromlist=["x"]))
    called = {name for name in METHODS if f"link.{name}(" in source}
    assert called and called <= set(METHODS)
    assert {"send", "on_state", "poll", "wait_for_room"} <= called


@pytest.mark.parametrize("mode", [LeadLink, SyncLink])
def test_each_link_mode_has_every_method_with_its_signature(mode):
    for name in METHODS:
        ours = inspect.signature(getattr(mode, name))
        theirs = inspect.signature(getattr(Link, name))
        assert list(ours.parameters) == list(theirs.parameters), (mode.__name__, name)
    assert mode.name in ("lead", "sync") and isinstance(mode.COMMAND_OPTIONS, dict)
