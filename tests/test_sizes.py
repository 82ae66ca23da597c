"""The house rules of docs/architecture.md: modules, classes and functions a reader holds at once.

About 600 lines a module, 300 a class, 80 a function (10 % over is "about"); a part beyond
that says why in its docstring ("Size exception"). Counted on the product's packages, from
their syntax trees (docstrings and comments included: they are read too).
"""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("sas_base", "planner", "sas_service", "robot_sim", "monitor", "sas_stack")
LIMITS = {"module": 600, "class": 300, "function": 80}  # [lines]
ABOUT = 1.1


def _parts(text: str, name: str):
    """(kind, where, lines, docstring) of a module's source and of its classes and functions."""
    tree = ast.parse(text)
    yield "module", name, text.count("\n"), ast.get_docstring(tree) or ""
    for node in ast.walk(tree):
        if isinstance(node, ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            kind = "class" if isinstance(node, ast.ClassDef) else "function"
            lines = node.end_lineno - node.lineno + 1
            yield kind, f"{name}:{node.lineno} {node.name}", lines, ast.get_docstring(node) or ""


def _over(text: str, name: str) -> list[str]:
    """The parts of a module beyond about their size that do not say why."""
    return [
        f"{kind} {where}: {lines} lines (about {LIMITS[kind]})"
        for kind, where, lines, doc in _parts(text, name)
        if lines > ABOUT * LIMITS[kind] and "Size exception" not in doc
    ]


def test_every_part_is_about_its_size_or_says_why():
    over = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            over += _over(path.read_text(), str(path.relative_to(ROOT)))
    assert not over, "\n".join(over)


def test_the_rule_sees_a_part_too_long_and_its_reason():
    long = 'def f():\n    """F."""\n' + "    x = 1\n" * 98
    assert _over(long, "m.py") == ["function m.py:1 f: 100 lines (about 80)"]
    excused = long.replace("F.", "F.\n\n    Size exception: one formula.")
    assert _over(excused, "m.py") == []
    assert _over("x = 1\n" * 700, "big.py") == ["module big.py: 700 lines (about 600)"]


def test_every_subpackage_says_whom_it_serves():
    """Each subpackage of a layer opens with a one-line docstring (docs/architecture.md)."""
    missing = []
    for package in PACKAGES:
        for init in sorted((ROOT / package).rglob("__init__.py")):
            doc = ast.get_docstring(ast.parse(init.read_text())) or ""
            if not doc.strip():
                missing.append(str(init.relative_to(ROOT)))
    assert not missing, missing
