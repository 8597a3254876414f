"""Small rigid-body helpers on numpy arrays; quaternions are xyzw throughout."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp


def quat_from_rpy(rpy) -> np.ndarray:
    return Rotation.from_euler("xyz", rpy).as_quat()


def rotate(quat, vector) -> np.ndarray:
    return Rotation.from_quat(quat).apply(vector)


def compose(pos_a, quat_a, pos_b, quat_b) -> tuple[np.ndarray, np.ndarray]:
    """Pose a ∘ b: b expressed in a's frame, returned in the world."""
    ra = Rotation.from_quat(quat_a)
    return np.asarray(pos_a) + ra.apply(pos_b), (ra * Rotation.from_quat(quat_b)).as_quat()


def to_local(pos, quat, point) -> np.ndarray:
    return Rotation.from_quat(quat).inv().apply(np.asarray(point) - np.asarray(pos))


def canonical(quat) -> np.ndarray:
    """The same rotation with w ≥ 0, so stored quaternions do not flip sign between frames."""
    quat = np.asarray(quat, dtype=np.float64)
    quat = quat / np.linalg.norm(quat)
    return -quat if quat[3] < 0 else quat


def angle_between(quat_a, quat_b) -> float:
    return float((Rotation.from_quat(quat_a).inv() * Rotation.from_quat(quat_b)).magnitude())


def slerp(quat_a, quat_b, fraction: float) -> np.ndarray:
    return Slerp([0.0, 1.0], Rotation.from_quat([quat_a, quat_b]))(fraction).as_quat()


def yaw_of(quat) -> float:
    return float(Rotation.from_quat(quat).as_euler("zyx")[0])
