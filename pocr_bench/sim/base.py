"""The interface every simulator backend implements.

The environment (:mod:`pocr_bench.sim.env`) owns everything that is not physics or rendering:
episode sampling, keyframe execution, recording, success checks, pouring and the state vector.
A backend only builds the scene from asset models and answers these calls, which is what keeps
one task file and one environment serving both PyBullet and SAPIEN.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

# Robot layout shared by the backends: 7 arm joints then 2 finger joints.
ARM_JOINTS = 7
ROBOT_DOF = 9
HOME_ARM = np.array([0.0, -0.5, 0.0, -2.3, 0.0, 1.8, 0.785])
FINGER_OPEN = 0.04

# The scene every backend builds: a table whose top is the plane z = 0, a floor below it, and a
# parking row high above and far from the camera for bodies an episode does not use.
TABLE_HALF = (0.6, 0.7, 0.025)
TABLE_CENTRE = (0.45, 0.0, -0.025)
TABLE_RGBA = (0.72, 0.6, 0.45, 1.0)
FLOOR_Z = -0.75
DROP_RGBA = (0.2, 0.45, 0.95, 1.0)
DROP_MASS = 0.002  # kg
PARK_Z = 2.0


def object_parking(index: int) -> list[float]:
    """Where task object ``index`` waits while it is not in the scene."""
    return [10.0 + index, 0.0, PARK_Z]


def drop_parking(index: int) -> list[float]:
    """Where water drop ``index`` waits until it is poured."""
    return [10.0 + index, 1.0, PARK_Z]


class Backend(ABC):
    sim_hz: int
    robot_id: int  # object id used for the robot in segmentation
    # Height above the table an object is spawned at: a small gap where the engine would
    # otherwise start it in penetration, none where dropping even 1 mm can rock it over.
    spawn_height: float

    @abstractmethod
    def restore_pristine(self) -> None:
        """Return the scene to its freshly built state (robot at home, objects parked)."""

    @abstractmethod
    def step_physics(self) -> None: ...

    # Objects -----------------------------------------------------------------------------
    @abstractmethod
    def get_object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]: ...

    @abstractmethod
    def set_object_pose(self, name: str, pos, quat) -> None: ...

    @abstractmethod
    def get_object_velocity(self, name: str) -> tuple[np.ndarray, np.ndarray]: ...

    @abstractmethod
    def set_object_velocity(self, name: str, linear, angular) -> None: ...

    @abstractmethod
    def get_link_pose(self, name: str, link: str) -> tuple[np.ndarray, np.ndarray]: ...

    @abstractmethod
    def get_joint_state(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities of the object's joints, in the asset's joint order."""

    @abstractmethod
    def set_joint_state(self, name: str, positions, velocities) -> None: ...

    @abstractmethod
    def set_object_color(self, name: str, rgba) -> None: ...

    # Robot -------------------------------------------------------------------------------
    @abstractmethod
    def get_robot_state(self) -> tuple[np.ndarray, np.ndarray]: ...

    @abstractmethod
    def set_robot_state(self, positions, velocities) -> None: ...

    @abstractmethod
    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]: ...

    @abstractmethod
    def inverse_kinematics(self, pos, quat) -> np.ndarray:
        """Arm joint targets (7) reaching the grasp-target pose."""

    @abstractmethod
    def command_arm(self, arm_targets) -> None: ...

    @abstractmethod
    def command_gripper(self, open_: bool) -> None: ...

    @abstractmethod
    def finger_contacts(self, name: str) -> tuple[bool, bool]:
        """Whether the left and the right finger touch the object."""

    # Water drops -------------------------------------------------------------------------
    @abstractmethod
    def get_drop_positions(self) -> np.ndarray: ...

    @abstractmethod
    def get_drop_velocities(self) -> np.ndarray: ...

    @abstractmethod
    def set_drop(self, index: int, pos, velocity) -> None: ...

    # Camera ------------------------------------------------------------------------------
    @abstractmethod
    def render(self, size: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """rgb uint8 (H, W, 3) and object-id segmentation int32 (H, W), 0 = background.

        ``size`` overrides the camera's image size for this frame only.
        """

    def close(self) -> None:
        pass
