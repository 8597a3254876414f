"""Small rigid-body helpers on numpy arrays; quaternions are xyzw throughout.

The per-tick ones (multiply, rotate, slerp, angle) are plain numpy: they run hundreds of times
per keyframe, where scipy's Rotation objects cost more than the physics step.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def quat_from_rpy(rpy) -> np.ndarray:
    return Rotation.from_euler("xyz", rpy).as_quat()


def quat_multiply(a, b) -> np.ndarray:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def quat_conjugate(q) -> np.ndarray:
    return np.array([-q[0], -q[1], -q[2], q[3]])


def rotate(quat, vector) -> np.ndarray:
    q = np.asarray(quat, dtype=np.float64)
    u, w = q[:3], q[3]
    v = np.asarray(vector, dtype=np.float64)
    t = 2.0 * cross(u, v)
    return v + w * t + cross(u, t)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b of two 3-vectors, or row by row of two (n, 3) arrays, in np.cross's arithmetic (the
    same bits) without its axis handling, which costs more than the product itself."""
    a, b = np.asarray(a), np.asarray(b)
    products = np.array(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ]
    )
    return products.T if products.ndim == 2 else products


def quat_to_matrix(quat) -> np.ndarray:
    """The 3x3 rotation matrix of a unit quaternion."""
    x, y, z, w = quat
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotation_vector(quat) -> np.ndarray:
    """Axis times angle (the shorter way round) of a unit quaternion."""
    q = canonical(quat)
    sine = float(np.linalg.norm(q[:3]))
    if sine < 1e-12:
        return 2.0 * q[:3]  # the small-angle limit
    return q[:3] * (2.0 * np.arctan2(sine, q[3]) / sine)


def compose(pos_a, quat_a, pos_b, quat_b) -> tuple[np.ndarray, np.ndarray]:
    """Pose a ∘ b: b expressed in a's frame, returned in the world."""
    return np.asarray(pos_a, dtype=np.float64) + rotate(quat_a, pos_b), quat_multiply(quat_a, quat_b)


def to_local(pos, quat, point) -> np.ndarray:
    return rotate(quat_conjugate(quat), np.asarray(point) - np.asarray(pos))


def canonical(quat) -> np.ndarray:
    """The same rotation with w ≥ 0, so stored quaternions do not flip sign between frames."""
    quat = np.asarray(quat, dtype=np.float64)
    quat = quat / np.linalg.norm(quat)
    return -quat if quat[3] < 0 else quat


def angle_between(quat_a, quat_b) -> float:
    dot = abs(float(np.dot(quat_a, quat_b))) / (np.linalg.norm(quat_a) * np.linalg.norm(quat_b))
    return 2.0 * float(np.arccos(min(1.0, dot)))


def slerp(quat_a, quat_b, fraction: float) -> np.ndarray:
    a, b = np.asarray(quat_a, dtype=np.float64), np.asarray(quat_b, dtype=np.float64)
    dot = float(np.dot(a, b))
    if dot < 0.0:  # take the short way round
        b, dot = -b, -dot
    if dot > 0.9995:
        q = a + fraction * (b - a)
        return q / np.linalg.norm(q)
    theta = np.arccos(dot)
    return (np.sin((1 - fraction) * theta) * a + np.sin(fraction * theta) * b) / np.sin(theta)
