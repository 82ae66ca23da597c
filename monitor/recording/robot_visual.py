"""The robot's visual shapes, from its URDF (via pinocchio), and their poses at given joints."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import rerun as rr

from sas_base.kinematics import RobotModel
from sas_base.style import rgb


def quaternions_xyzw(rotations: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4), x y z w, of rotation matrices (..., 3, 3), vectorised.

    Pinocchio converts one matrix at a time; the monitor converts thousands per second, so
    this is Shepperd's method on whole arrays (the largest of the four candidate components is
    computed first, for accuracy). Tested against pinocchio.
    """
    r = rotations.reshape(-1, 3, 3)
    trace = r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2]
    candidates = np.stack(
        [trace, r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]], axis=1
    )  # 4w² - 1 + ..., 4x² ..., picks the best-conditioned pivot
    pivot = np.argmax(candidates, axis=1)
    q = np.empty((len(r), 4))
    for case in range(4):
        m = pivot == case
        if not m.any():
            continue
        rm = r[m]
        if case == 0:
            s = np.sqrt(1.0 + trace[m]) * 2.0
            q[m] = np.stack(
                [
                    (rm[:, 2, 1] - rm[:, 1, 2]) / s,
                    (rm[:, 0, 2] - rm[:, 2, 0]) / s,
                    (rm[:, 1, 0] - rm[:, 0, 1]) / s,
                    0.25 * s,
                ],
                axis=1,
            )
        elif case == 1:
            s = np.sqrt(1.0 + rm[:, 0, 0] - rm[:, 1, 1] - rm[:, 2, 2]) * 2.0
            q[m] = np.stack(
                [
                    0.25 * s,
                    (rm[:, 0, 1] + rm[:, 1, 0]) / s,
                    (rm[:, 0, 2] + rm[:, 2, 0]) / s,
                    (rm[:, 2, 1] - rm[:, 1, 2]) / s,
                ],
                axis=1,
            )
        elif case == 2:
            s = np.sqrt(1.0 + rm[:, 1, 1] - rm[:, 0, 0] - rm[:, 2, 2]) * 2.0
            q[m] = np.stack(
                [
                    (rm[:, 0, 1] + rm[:, 1, 0]) / s,
                    0.25 * s,
                    (rm[:, 1, 2] + rm[:, 2, 1]) / s,
                    (rm[:, 0, 2] - rm[:, 2, 0]) / s,
                ],
                axis=1,
            )
        else:
            s = np.sqrt(1.0 + rm[:, 2, 2] - rm[:, 0, 0] - rm[:, 1, 1]) * 2.0
            q[m] = np.stack(
                [
                    (rm[:, 0, 2] + rm[:, 2, 0]) / s,
                    (rm[:, 1, 2] + rm[:, 2, 1]) / s,
                    0.25 * s,
                    (rm[:, 1, 0] - rm[:, 0, 1]) / s,
                ],
                axis=1,
            )
    return q.reshape(*rotations.shape[:-2], 4)


class RobotVisual:
    """Visual shapes of the robot's URDF (via pinocchio) and their poses at given joints.

    Args:
        robot: The loaded robot model; its pinocchio model is shared, with a Data of our own.
    """

    def __init__(self, robot: RobotModel) -> None:
        self.robot = robot
        self.model = robot.model
        self.geometry = pin.buildGeomFromUrdf(
            self.model, str(robot.urdf_path), pin.GeometryType.VISUAL
        )
        self.data = self.model.createData()
        self.geometry_data = self.geometry.createData()
        self.names = [obj.name for obj in self.geometry.geometryObjects]
        self.tool_frame = robot.tool_frame_id

    def log_shapes(self, rec: rr.RecordingStream) -> None:
        """Static shapes, each in its link's frame."""
        for obj in self.geometry.geometryObjects:
            shape = obj.geometry
            color = [150, 155, 165] if "tool" not in obj.name else rgb("om_candidate")
            if hasattr(shape, "halfSide"):
                archetype = rr.Boxes3D(half_sizes=[list(shape.halfSide)], colors=[color])
            else:
                archetype = rr.Cylinders3D(
                    lengths=[2 * shape.halfLength], radii=[shape.radius], colors=[color]
                )
            rec.log(f"robot/{obj.name}", archetype, static=True)

    def poses(self, q_batch: np.ndarray) -> tuple[np.ndarray, ...]:
        """Poses at each configuration of ``q_batch`` (n, 6).

        Returns shape translations (n, g, 3), shape rotations (n, g, 3, 3), tool position
        (n, 3) and tool rotation (n, 3, 3).
        """
        n, g = len(q_batch), len(self.names)
        model, data, frame = self.model, self.data, self.tool_frame
        geometry, geometry_data = self.geometry, self.geometry_data
        homogeneous = np.empty((n, g + 1, 4, 4))  # the shapes', then the tool's
        for i, q in enumerate(q_batch):
            pin.updateGeometryPlacements(model, data, geometry, geometry_data, q)  # FK included
            row = homogeneous[i]
            for k, placement in enumerate(geometry_data.oMg):
                row[k] = placement.homogeneous
            row[g] = pin.updateFramePlacement(model, data, frame).homogeneous
        return (
            homogeneous[:, :g, :3, 3],
            homogeneous[:, :g, :3, :3],
            homogeneous[:, g, :3, 3],
            homogeneous[:, g, :3, :3],
        )
