"""The paper lab's shared parts: the paper's lines, p̄, the branch rule, the results file.

``sas-stack paper table1|fig3-6|fig7|fig9|pareto`` reproduce the paper's Table I and figures on this
model, beside its numbers (:mod:`sas_stack.lab.table1`, :mod:`sas_stack.lab.fig3_6`,
:mod:`sas_stack.lab.fig7`, :mod:`sas_stack.lab.fig9`); :func:`update_results` puts their
markdown into ``docs/results.md``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sas_stack.lab import scan

P_BAR = scan.SINGULAR_POINT


# every line starts on the IK branch whose pre-flight passes (``[robot] branch = "auto"``), as a
# user sets it: below p̄ the seed's wrist (q5 > 0) would take joint 4 past its 210° range
BRANCH = "auto"


LINES = {  # start, end [m]; the vertical 5 mm from p̄ in x, the horizontal 3.5 mm above it
    "vertical": ((0.005, 0.83, 0.90), (0.005, 0.83, 1.25)),
    "horizontal": ((0.65, 0.83, 1.0805), (-0.2, 0.83, 1.0805)),
}


def columns(table: Sequence[dict[str, Any]]) -> list[str]:
    """Every key of the rows, in first-seen order (the hybrid's only on its rows)."""
    return list(dict.fromkeys(key for row in table for key in row))


def fmt(value: Any, digits: int = 2) -> str:
    """A table cell: "—" for none, floats to ``digits`` decimals."""
    if value is None or value == "":
        return "—"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def pyplot():
    """Matplotlib's pyplot on the Agg backend (no display), imported when first needed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


# ------------------------------------------------------------------ docs/results.md
FIGURES = {  # the PNGs each command writes, linked from its block of the results file
    "table1": (),
    "fig3-6": ("fig3_joint4", "fig4_alpha", "fig5_beta", "fig6_gamma"),
    "fig7": ("fig7",),
    "fig9": (),
    "pareto": (),
}


def update_results(results: Path, what: str, out_dir: Path) -> None:
    """Put ``what``'s markdown (and PNGs) from ``out_dir`` into ``results`` between its markers.

    The block between ``<!-- sas-stack paper WHAT -->`` and ``<!-- end WHAT -->`` is replaced;
    the PNGs are copied to ``figures/`` beside ``results`` and linked under the table.

    Raises:
        ValueError: ``results`` has no such markers (one line, for the CLI's exit code 2).
    """
    import shutil

    begin, end = f"<!-- sas-stack paper {what} -->", f"<!-- end {what} -->"
    text = results.read_text()
    if text.count(begin) != 1 or text.count(end) != 1 or text.index(begin) > text.index(end):
        raise ValueError(f"{results}: needs one '{begin}' ... '{end}' block for paper {what}")
    name = "fig3_6" if what == "fig3-6" else what
    block = (out_dir / f"{name}.md").read_text()
    figures = results.parent / "figures"
    for png in FIGURES[what]:
        figures.mkdir(exist_ok=True)
        shutil.copyfile(out_dir / f"{png}.png", figures / f"{png}.png")
        block += f"\n![{png}](figures/{png}.png)\n"
    head, rest = text.split(begin)
    _, tail = rest.split(end)
    results.write_text(f"{head}{begin}\n{block}{end}{tail}")
