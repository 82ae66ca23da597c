"""What a screenshot of the served Rerun view shows, measured on its pixels.

The web viewer draws everything into one WebGL canvas, so the page has no DOM to query: the
checks read the picture. The layout is the monitor's blueprint (monitor/recording/recorder.py): the
3D
robot top left, the alarm table below it, Fig. 3 (joints 4 and 6, four panels) on the right.
Colours are the project's palette (sas_base.style).
"""

from __future__ import annotations

import matplotlib.image as mpimg
import numpy as np

from sas_base.style import rgb

ROBOT_GREY = [150, 155, 165]  # the links' colour (monitor.recording.recorder.RobotVisual)


def read_png(path) -> np.ndarray:
    """(H, W, 3) integers 0-255."""
    return (mpimg.imread(str(path))[:, :, :3] * 255).round().astype(int)


def _longest_runs(mask: np.ndarray) -> np.ndarray:
    """The longest run of True in each row of ``mask`` (H, W) -> (H,)."""
    best = np.zeros(mask.shape[0], dtype=int)
    current = np.zeros(mask.shape[0], dtype=int)
    for column in mask.T:
        current = np.where(column, current + 1, 0)
        np.maximum(best, current, out=best)
    return best


def _near(image: np.ndarray, colour, tolerance: int = 60) -> np.ndarray:
    return np.abs(image - np.array(colour)).sum(axis=2) < tolerance


def measure(image: np.ndarray) -> dict[str, float]:
    """Figures of a screenshot (1600 x 900 or so).

    - ``robot_height``: the robot's links' height in the 3D view, as a fraction of it (the arm
      standing up and in sight, not its links piled at the origin);
    - ``path_pixels``: the planner's path (sky blue) in the 3D view;
    - ``bound_lines``: horizontal lines (the palette's black bounds) at least 9 % of the width
      long in the plots, counted by height (Fig. 3: two panels side by side, two bounds each,
      so 4 rows of lines);
    - ``signal_pixels``: the executed q̇ and q̈ (blue) in the plots;
    - ``violation_lines``: vertical lines of the violation colour at least 15 % of the height
      in the plots (the marks of a violation or a stop);
    - ``alarm_text``: dark pixels of the alarm table (its header, its rows);
    - ``alarm_errors``: red pixels there (the ERROR level of a row).
    """
    height, width, _ = image.shape
    left, right = slice(0, int(0.38 * width)), slice(int(0.42 * width), width)
    view3d = image[int(0.07 * height) : int(0.66 * height), left]
    grey = _near(view3d, ROBOT_GREY)
    rows = np.flatnonzero(grey.any(axis=1))
    robot_height = (rows.max() - rows.min()) / len(view3d) if len(rows) > 1 else 0.0
    plots = image[:, right]
    dark = plots.sum(axis=2) < 250
    line_rows = _longest_runs(dark) >= int(0.09 * width)
    bound_lines = int(np.sum(np.diff(line_rows.astype(int)) == 1) + line_rows[0])
    violation = _near(plots, rgb("violation"))
    columns = (_longest_runs(violation.T) >= int(0.15 * height)).astype(int)
    violation_lines = int(np.sum(np.diff(columns) == 1) + columns[0])
    table = image[int(0.72 * height) : int(0.97 * height), left]
    red = (table[:, :, 0] > 150) & (table[:, :, 1] < 90) & (table[:, :, 2] < 90)
    return {
        "robot_height": float(robot_height),
        "path_pixels": int(_near(view3d, rgb("nominal")).sum()),
        "bound_lines": bound_lines,
        "signal_pixels": int(_near(plots, rgb("signal")).sum()),
        "violation_lines": violation_lines,
        "alarm_text": int((table.sum(axis=2) < 200).sum()),
        "alarm_errors": int(red.sum()),
    }


def complete(figures: dict[str, float], violation: bool) -> list[str]:
    """What the view still lacks (empty: the robot, Fig. 3 with its bounds and the alarms).

    ``violation``: the run broke a bound (SAS off): its mark and its ERROR rows must show;
    else there must be none.
    """
    wanted = {
        "robot_height": figures["robot_height"] >= 0.3,
        "path_pixels": figures["path_pixels"] >= 20,
        "bound_lines": figures["bound_lines"] >= 4,
        "signal_pixels": figures["signal_pixels"] >= 500,
        "alarm_text": figures["alarm_text"] >= 150,
        "violation_lines": (figures["violation_lines"] >= 1) == violation,
        "alarm_errors": (figures["alarm_errors"] >= 30) == violation,
    }
    return [name for name, ok in wanted.items() if not ok]
