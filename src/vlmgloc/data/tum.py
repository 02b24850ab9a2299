"""TUM trajectory files (``t x y z qx qy qz qw`` per line), the format evo and most SLAM tools read.

Planar poses are written with ``z = 0`` and a yaw-only quaternion; reading a 3D file keeps the yaw.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from vlmgloc.errors import TrajectoryError
from vlmgloc.geometry import quaternion_to_yaw, yaw_to_quaternion

__all__ = ["Trajectory", "read_tum", "write_tum"]


class Trajectory:
    """Timestamps ``(N,)`` and planar poses ``(N, 3)``, sorted by time."""

    def __init__(self, t: ArrayLike, poses: ArrayLike):
        self.t = np.asarray(t, dtype=np.float64).reshape(-1)
        self.poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        if len(self.t) != len(self.poses):
            raise TrajectoryError(f"{len(self.t)} timestamps but {len(self.poses)} poses")

    def __len__(self) -> int:
        return len(self.t)


def write_tum(path: str | Path, t: ArrayLike, poses: ArrayLike) -> Path:
    """Write planar poses as a TUM file (atomically: a crash never leaves half a file)."""
    traj = Trajectory(t, poses)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    q = yaw_to_quaternion(traj.poses[:, 2])
    lines = [
        f"{ti:.9f} {p[0]:.6f} {p[1]:.6f} 0.000000 {qi[0]:.9f} {qi[1]:.9f} {qi[2]:.9f} {qi[3]:.9f}"
        for ti, p, qi in zip(traj.t, traj.poses, q)
    ]
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text("\n".join(lines) + ("\n" if lines else ""))
    tmp.replace(path)
    return path


def read_tum(path: str | Path) -> Trajectory:
    """Read a TUM file; ``#`` comments and blank lines are skipped, anything else malformed is an error."""
    path = Path(path)
    if not path.is_file():
        raise TrajectoryError("trajectory file not found", path=path)
    times: list[float] = []
    rows: list[list[float]] = []
    for number, raw in enumerate(path.read_text().splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.replace(",", " ").split()
        if len(fields) != 8:
            raise TrajectoryError(f"expected 8 values 't x y z qx qy qz qw', got {len(fields)}", path=path, line=number)
        try:
            values = [float(v) for v in fields]
        except ValueError:
            raise TrajectoryError(f"non-numeric value in '{line}'", path=path, line=number) from None
        if not np.all(np.isfinite(values)):
            raise TrajectoryError("NaN or infinite value", path=path, line=number)
        norm = np.linalg.norm(values[4:8])
        if norm < 1e-9:
            raise TrajectoryError("zero quaternion", path=path, line=number)
        if times and values[0] <= times[-1]:
            raise TrajectoryError(
                f"timestamp {values[0]} is not after the previous {times[-1]}", path=path, line=number
            )
        times.append(values[0])
        rows.append(values[1:8])
    data = np.asarray(rows, dtype=np.float64).reshape(-1, 7)
    yaw = quaternion_to_yaw(data[:, 3:7]) if len(data) else np.zeros(0)
    return Trajectory(times, np.column_stack([data[:, 0], data[:, 1], yaw]) if len(data) else np.zeros((0, 3)))
