"""docs/config.md lists every key the validators accept, and is what the generator writes."""

from pathlib import Path

from sas_service.core.config import SECTIONS
from sas_stack.tools.config_reference import SCENARIO_KEYS, render, validator_keys

DOC = Path(__file__).resolve().parents[1] / "docs" / "config.md"


def test_every_scenario_key_the_validators_accept_is_documented_and_no_other():
    assert set(SCENARIO_KEYS) == validator_keys()


def test_every_sas_key_is_in_the_reference_with_its_default_from_sas_toml():
    text = render()
    for section, keys in SECTIONS.items():
        for key in keys:
            assert f"| [{section}] | `{key}` |" in text, (section, key)
    assert "| [modifier] | `preview` | `[25, 50" in text  # config/sas.toml's value


def test_docs_config_md_is_up_to_date():
    assert DOC.read_text() == render(), (
        "docs/config.md is out of date: python -m sas_stack.tools.config_reference > docs/config.md"
    )
