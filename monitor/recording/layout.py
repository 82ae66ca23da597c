"""The recording's layout: its entities and series, and the blueprint of the viewer.

Timelines: ``tick`` (sequence) and ``sim_time`` (duration, seconds). Entities:

- ``robot/<link>``: the URDF's visual shapes (static) moved by per-tick transforms;
- ``world/singular_point``, ``world/tool/nominal``, ``world/tool/actual``, ``world/tool/frame``;
- ``joints/j<n>/velocity`` and ``joints/j<n>/acceleration``: three series each, the commanded
  value and its lower and upper bounds;
- ``sas/<alpha|beta|gamma>/angle`` (value and the OM's candidate), ``.../rate`` and ``.../acc``
  (value and equivalent bounds): the paper's Figs. 4-6;
- ``sas/flags`` (SD alarm, SAS status code, LP case code), ``sas/lp_iterations``,
  ``sas/compute_us``, ``sas/path_clock``;
- ``alarms``: text log.

The blueprint is built in one function (:func:`blueprint`) from named parts.
"""

from __future__ import annotations

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

ROBOT_HEIGHT = 1.5  # [m] about the Smart SiX's reach above its base, for the 3D framing
AXES = ("alpha", "beta", "gamma")
GREEK = {"alpha": "α", "beta": "β", "gamma": "γ"}
VELOCITY = [f"joints/j{j}/velocity" for j in range(1, 7)]
ACCELERATION = [f"joints/j{j}/acceleration" for j in range(1, 7)]
DEVIATION = [(f"sas/{a}/angle", f"sas/{a}/rate", f"sas/{a}/acc") for a in AXES]


SERIES = {  # entity suffix -> names of its series, in order
    "velocity": ["q̇", "lower bound", "upper bound"],
    "acceleration": ["q̈", "lower bound", "upper bound"],
    "angle": ["value", "OM candidate"],
    "rate": ["first derivative", "lower bound", "upper bound"],
    "acc": ["second derivative", "lower bound", "upper bound"],
    "flags": ["SD alarm", "SAS status", "LP case"],
    "path_clock": ["ṡ (path speed / nominal)", "time lost [s]"],
}
_BOUNDED = ["signal", "bound", "bound"]
SERIES_COLORS = {  # entity suffix -> the palette's colour of each series (sas_base.style)
    "velocity": _BOUNDED,
    "acceleration": _BOUNDED,
    "angle": ["signal", "om_candidate"],
    "rate": _BOUNDED,
    "acc": _BOUNDED,
    "flags": ["violation", "sas", "nominal"],
    "path_clock": ["signal", "violation"],
}


PEAKS_KEPT = {"velocity", "acceleration", "rate", "acc"}  # series drawn with their extremes


def framing(points: np.ndarray) -> rrb.archetypes.EyeControls3D:
    """A 3D eye that shows the robot and the path: ``points`` (n, 3) [m], the base included.

    It looks at the middle of their bounding box (and of the arm's height) from the front
    right, above, from far enough for the whole box to fit in the view.
    """
    box = np.vstack([points, [[0.0, 0.0, 0.0], [0.0, 0.0, ROBOT_HEIGHT]]])
    low, high = box.min(axis=0), box.max(axis=0)
    target = (low + high) / 2.0
    size = float(np.linalg.norm(high - low))
    direction = np.array([1.0, -1.3, 0.7]) / np.linalg.norm([1.0, -1.3, 0.7])
    return rrb.archetypes.EyeControls3D(
        position=(target + direction * (1.4 * size + 0.5)).tolist(),
        look_target=target.tolist(),
        eye_up=[0.0, 0.0, 1.0],
    )


def blueprint(
    points: np.ndarray | None = None, whole_run: bool = False, dt: float = 0.002
) -> rrb.Blueprint:
    """The layout: the robot in 3D, Figs. 3-6 of the paper, SAS and link status, alarms.

    ``points``: where the path goes [m] (n, 3), to frame the 3D view on it and the robot.
    ``whole_run``: the run has ended; every plot shows all of it, from the first tick to the
    last (while it runs the plots follow the latest ticks).
    ``dt``: the tick [s]; the viewer plays a run back at the robot's own rate (1/dt ticks per
    second), not at 30 ticks per second.
    """
    everything = rrb.TimeRange(
        start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite()
    )
    axis = rrb.TimeAxis(view_range=everything) if whole_run else None

    def series(origin: str, title: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(origin=origin, name=title, axis_x=axis)

    figure3 = rrb.Grid(
        series("joints/j4/velocity", "Fig. 3a: joint 4 velocity [rad/s]"),
        series("joints/j4/acceleration", "Fig. 3b: joint 4 acceleration [rad/s²]"),
        series("joints/j6/velocity", "joint 6 velocity [rad/s]"),
        series("joints/j6/acceleration", "joint 6 acceleration [rad/s²]"),
        name="Fig. 3: joints 4 and 6",
    )
    deviation = [
        rrb.Vertical(
            series(f"sas/{a}/angle", f"{GREEK[a]} and the OM's {GREEK[a]}̂ [deg]"),
            series(f"sas/{a}/rate", f"{GREEK[a]}̇ and its equivalent bounds [deg/s]"),
            series(f"sas/{a}/acc", f"{GREEK[a]}̈ and its equivalent bounds [deg/s²]"),
            name=f"Fig. {4 + i}: {a}",
        )
        for i, a in enumerate(AXES)
    ]
    joints = rrb.Grid(
        *[series(f"joints/j{j}/velocity", f"joint {j} velocity") for j in range(1, 7)],
        name="All joints",
    )
    status = rrb.Vertical(
        series("sas/flags", "SD alarm, SAS status, LP case"),
        series("sas/lp_iterations", "LP pivots"),
        series("sas/compute_us", "SAS compute time [µs]"),
        series("sas/path_clock", "hybrid: path speed ṡ and time lost [s]"),
        name="SAS and link",
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(
                    origin="/",
                    contents=["robot/**", "world/**"],
                    name="Robot",
                    eye_controls=framing(np.zeros((1, 3)) if points is None else points),
                ),
                rrb.TextLogView(origin="alarms", name="Alarms"),
                row_shares=[3, 1],
            ),
            rrb.Tabs(figure3, *deviation, joints, status),
            column_shares=[2, 3],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        # the plots' time is the tick (the SDK's own log_time would show nothing: every
        # sample is logged on ``tick`` and ``sim_time``); the bar stays to scrub the run
        rrb.TimePanel(state="collapsed", timeline="tick", fps=1.0 / dt),
    )


def time_columns(ticks: list[int], dt: float) -> list[rr.TimeColumn]:
    """The two timelines' columns of ``ticks``: ``tick`` and ``sim_time`` (tick x ``dt`` [s])."""
    array = np.asarray(ticks, dtype=np.int64)
    return [
        rr.TimeColumn("tick", sequence=array),
        rr.TimeColumn("sim_time", duration=array * dt),
    ]
