"""``docs/config.md``: every key of a scenario and of ``config/*.toml``, from the validators.

The keys come from the validators' own sets (``sas_base.config``, ``planner.config``,
``sas_service.core.config``), the SAS parameters' defaults and meanings from ``config/sas.toml``
itself (its values and inline comments), the scenario keys' units and defaults from
:data:`SCENARIO_KEYS` below, which a test holds equal to the validators' sets. Regenerate with

    python -m sas_stack.tools.config_reference > docs/config.md

(``tests/test_config_reference.py`` fails when the file is out of date).
"""

from __future__ import annotations

import sys
import tomllib

from planner.config import ORIENTATION_KEYS, PATH_KEYS, TIME_LAW_KEYS
from sas_base.config import (
    BOUND_KEYS,
    ROBOT_KEYS,
    SCENARIO_SECTIONS,
    config_dir,
    scenario_names,
)
from sas_service.core.config import SECTIONS as SAS_SECTIONS

# (section, key) → (unit, default, allowed values, meaning); "required" as the default
SCENARIO_KEYS: dict[tuple[str, str], tuple[str, str, str, str]] = {
    ("", "description"): ("", "the file's name", "text", "one line shown by the CLI"),
    ("", "bounds"): (
        "",
        '"paper"',
        "a set of config/bounds.toml, or {velocity, acceleration}",
        "the joint bounds the controller checks",
    ),
    ("path", "kind"): ("", '"line"', '"line", "polyline"', "the path's shape"),
    ("path", "points"): ("m", "required", "2 (line) or more points [x, y, z]", "its corners"),
    ("time_law", "speed"): ("m/s", "required", "(0, 2]", "cruise speed"),
    ("time_law", "acceleration"): ("m/s²", "2.0", "> 0", "largest path acceleration"),
    ("time_law", "jerk"): ("m/s³", "20.0", "> 0", "largest path jerk"),
    ("time_law", "dwell"): ("s", "0.1", "[0, 60]", "rest before and after the motion"),
    ("orientation", "rpy"): (
        "rad",
        "rpy or rpy_deg",
        "3 numbers",
        "R = Rx(α) Ry(β) Rz(γ) at the start",
    ),
    ("orientation", "rpy_deg"): ("deg", "rpy or rpy_deg", "3 numbers", "the same in degrees"),
    ("orientation", "end_rpy"): ("rad", "= rpy", "3 numbers", "at the end (geodesic between)"),
    ("orientation", "end_rpy_deg"): ("deg", "= rpy", "3 numbers", "the same in degrees"),
    ("robot", "initial_q_deg"): ("deg", "required", "6 numbers", "seed of the IK branch"),
    ("robot", "branch"): (
        "",
        '"seed"',
        '"seed", "auto" or a branch name (front/up/q5+)',
        "which IK branch the motion starts on",
    ),
}
BOUND_SET_KEYS = {
    "velocity": ("rad/s", "required", "> 0, or 6 numbers", "|q̇| bound of each joint"),
    "acceleration": ("rad/s²", "required", "> 0, or 6 numbers", "|q̈| bound of each joint"),
}


def validator_keys() -> set[tuple[str, str]]:
    """Every (section, key) a scenario's validators accept ("" = the top level)."""
    top = {("", k) for k in SCENARIO_SECTIONS if k in ("description", "bounds")}
    keys = {("path", k) for k in PATH_KEYS} | {("time_law", k) for k in TIME_LAW_KEYS}
    keys |= {("orientation", k) for k in ORIENTATION_KEYS} | {("robot", k) for k in ROBOT_KEYS}
    return top | keys


def _sas_comments() -> dict[tuple[str, str], str]:
    """The inline comment of each key of config/sas.toml (its meaning and unit)."""
    comments: dict[tuple[str, str], str] = {}
    section = ""
    last = None
    for line in (config_dir() / "sas.toml").read_text().splitlines():
        stripped = line.strip()
        if stripped.startswith("["):
            section, last = stripped.split("]")[0].strip("[ "), None
            continue
        if "=" in stripped and not stripped.startswith("#"):
            key = stripped.split("=")[0].strip()
            comment = line.split("#", 1)[1].strip() if "#" in line else ""
            comments[(section, key)] = comment
            last = (section, key)
        elif stripped.startswith("#") and last is not None and line.startswith(" "):
            comments[last] += " " + stripped.lstrip("# ").strip()  # a continued comment
    return comments


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def render() -> str:
    """The whole of docs/config.md."""
    defaults = tomllib.loads((config_dir() / "sas.toml").read_text())
    comments = _sas_comments()
    lines = [
        "# Configuration reference",
        "",
        "Generated from the validators by `python -m sas_stack.tools.config_reference`",
        "(a test keeps it in sync). A wrong key or value is one line naming the file, the key and",
        "the allowed values, exit code 2.",
        "",
        "## Scenarios",
        "",
        f"Built-in: {', '.join(f'`{n}`' for n in scenario_names())} (`config/scenarios/`); any",
        "other TOML file by its path. Keys (a `[sas]` table overrides `config/sas.toml`'s,",
        "below, for that scenario):",
        "",
        "| section | key | unit | default | allowed | meaning |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for (section, key), (unit, default, allowed, meaning) in SCENARIO_KEYS.items():
        where = f"[{section}]" if section else "(top)"
        lines.append(
            f"| {where} | `{key}` | {unit} | {_cell(default)} | {_cell(allowed)} | {meaning} |"
        )
    lines += [
        "",
        "## config/bounds.toml",
        "",
        "Named bound sets (`paper`, `B1`, `B2`), each a table of:",
        "",
        "| key | unit | default | allowed | meaning |",
        "| --- | --- | --- | --- | --- |",
    ]
    for key in sorted(BOUND_KEYS):
        unit, default, allowed, meaning = BOUND_SET_KEYS[key]
        lines.append(f"| `{key}` | {unit} | {default} | {allowed} | {meaning} |")
    lines += [
        "",
        "## config/sas.toml (and a scenario's `[sas]`)",
        "",
        "The defaults are the file's values; the meaning and unit its comments.",
        "",
        "| section | key | default | meaning |",
        "| --- | --- | --- | --- |",
    ]
    in_file = list(comments)  # the file's own order (its comments read on from line to line)
    for section, keys in SAS_SECTIONS.items():
        ordered = [k for s, k in in_file if s == section and k in keys]
        for key in ordered + sorted(set(keys) - set(ordered)):
            value = defaults.get(section, {}).get(key, "—")
            shown = str(value).lower() if isinstance(value, bool) else repr(value)
            meaning = comments.get((section, key), "")
            lines.append(f"| [{section}] | `{key}` | `{_cell(shown)}` | {_cell(meaning)} |")
    return "\n".join(lines) + "\n"


def main() -> int:
    """Write docs/config.md's text to stdout."""
    sys.stdout.write(render())
    return 0


if __name__ == "__main__":
    sys.exit(main())
