"""Whether the Panda can reach a pose: its kinematics from Franka's published parameters.

RLBench draws a task's placement again when a demo waypoint cannot be reached. Here that test is
kinematic and belongs to no simulator, so a seed redraws the same placements on PyBullet and on
SAPIEN: forward kinematics from the Denavit-Hartenberg table of Franka's documentation (modified
convention), and damped least squares from the home posture within the joint limits. The grasp
target sits 0.105 m beyond the hand's flange, turned -45° about its axis, as in pybullet_data's
``panda.urdf`` (tests/sim/test_reach.py checks the chain against PyBullet's own).
"""

from __future__ import annotations

import math

import numpy as np

from .base import HOME_ARM
from .geometry import angle_between, canonical, compose, cross, quat_from_rpy, quat_to_matrix

# The Panda hand is symmetric under a half turn about its approach axis.
HALF_TURN = quat_from_rpy((0.0, 0.0, math.pi))
HOME_QUAT = quat_from_rpy((math.pi, 0.0, 0.0))

# (a_{i-1}, d_i, alpha_{i-1}) of joints 1-7, then the flange (theta = 0).
DH = (
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -math.pi / 2),
    (0.0, 0.316, math.pi / 2),
    (0.0825, 0.0, math.pi / 2),
    (-0.0825, 0.384, -math.pi / 2),
    (0.0, 0.0, math.pi / 2),
    (0.088, 0.0, math.pi / 2),
)
FLANGE_D = 0.107
GRASP_D = 0.105
GRASP_YAW = -math.pi / 4
LOWER = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
UPPER = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])

# A pose counts as reached within these; the keyframe controller's own tolerance is tighter, but
# a pose the solver misses by less than this is one it reaches from a better start.
POSITION_TOLERANCE_M = 0.005
ROTATION_TOLERANCE_RAD = 0.03
ITERATIONS = 200
DAMPING = 0.05
MAX_STEP_RAD = 0.3  # a Newton step larger than this overshoots far from the solution


def _link(a: float, d: float, alpha: float, theta: float) -> np.ndarray:
    ca, sa, ct, st = math.cos(alpha), math.sin(alpha), math.cos(theta), math.sin(theta)
    return np.array(
        [
            [ct, -st, 0.0, a],
            [st * ca, ct * ca, -sa, -sa * d],
            [st * sa, ct * sa, ca, ca * d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def _frames(q) -> list[np.ndarray]:
    """The world transform after each joint (7), then the grasp target's."""
    transform, frames = np.eye(4), []
    for (a, d, alpha), theta in zip(DH, q):
        transform = transform @ _link(a, d, alpha, theta)
        frames.append(transform)
    grasp = _link(0.0, FLANGE_D + GRASP_D, 0.0, GRASP_YAW)
    frames.append(transform @ grasp)
    return frames


def grasp_pose(q) -> np.ndarray:
    """The grasp target's 4x4 world transform at arm joints ``q``."""
    return _frames(q)[-1]


def _jacobian(frames: list[np.ndarray]) -> np.ndarray:
    joints = np.array(frames[:-1])
    axes, lever = joints[:, :3, 2], frames[-1][:3, 3] - joints[:, :3, 3]
    return np.concatenate([cross(axes, lever).T, axes.T])


def _rotation_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """The rotation vector taking ``current`` to ``target`` (both 3x3), in the world frame."""
    relative = target @ current.T
    cosine = np.clip((np.trace(relative) - 1.0) / 2.0, -1.0, 1.0)
    angle = math.acos(cosine)
    axis = np.array(
        [relative[2, 1] - relative[1, 2], relative[0, 2] - relative[2, 0], relative[1, 0] - relative[0, 1]]
    )
    if angle < 1e-9:
        return np.zeros(3)
    if math.pi - angle < 1e-6:  # a half turn: R + I is 2 a aᵀ, so any nonzero column is along a
        columns = relative + np.eye(3)
        axis = columns[:, np.argmax(np.linalg.norm(columns, axis=0))]
        return axis / np.linalg.norm(axis) * angle
    return axis / (2.0 * math.sin(angle)) * angle


def solve(pos, quat, start=HOME_ARM) -> np.ndarray | None:
    """Arm joints within the limits that put the grasp target at ``pos`` with orientation
    ``quat`` (xyzw, world), found from ``start``; None where none is found."""
    target_rotation, target_pos = quat_to_matrix(quat), np.asarray(pos, dtype=np.float64)
    q = np.asarray(start, dtype=np.float64).copy()
    for _ in range(ITERATIONS):
        frames = _frames(q)
        tip = frames[-1]
        error = np.concatenate([target_pos - tip[:3, 3], _rotation_error(target_rotation, tip[:3, :3])])
        if (
            np.linalg.norm(error[:3]) < POSITION_TOLERANCE_M
            and np.linalg.norm(error[3:]) < ROTATION_TOLERANCE_RAD
        ):
            return q
        jacobian = _jacobian(frames)
        step = jacobian.T @ np.linalg.solve(jacobian @ jacobian.T + DAMPING**2 * np.eye(6), error)
        step *= min(1.0, MAX_STEP_RAD / max(np.abs(step).max(), 1e-12))
        q = np.clip(q + step, LOWER, UPPER)
    return None


def reachable(poses) -> bool:
    """Whether the arm reaches each of ``poses`` ((pos, quat) pairs) in turn from its home
    posture, each solved from the joints of the one before, as the arm moves through them."""
    q = HOME_ARM
    for pos, quat in poses:
        q = solve(pos, quat, q)
        if q is None:
            return False
    return True


def waypoint_pose(frame_pose, waypoint) -> tuple[np.ndarray, np.ndarray]:
    """A task file's waypoint in the world: its frame's position and ``rotation_frame``'s axes
    (``frame_pose(name) -> (pos, quat)``); a yaw-symmetric one takes whichever of its two half
    turns is nearer the hand's home orientation."""
    frame_pos, _ = frame_pose(waypoint.frame)
    _, frame_quat = frame_pose(waypoint.rotation_frame)
    pos, quat = compose(frame_pos, frame_quat, waypoint.xyz, quat_from_rpy(np.radians(waypoint.rpy_deg)))
    if waypoint.yaw_symmetric:
        flipped = compose(pos, quat, (0, 0, 0), HALF_TURN)[1]
        if angle_between(flipped, HOME_QUAT) < angle_between(quat, HOME_QUAT):
            quat = flipped
    return pos, canonical(quat)
