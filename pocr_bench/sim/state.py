"""A keyframe env's whole state as one flat float64 vector, and back.

Named parts sit at fixed slices laid out from the task alone (its objects' joints, its drops),
so a state from one env restores another env of the same task exactly, and a demo file records
the layout beside its dense states.
"""

from __future__ import annotations

import numpy as np

from .base import ARM_JOINTS, ROBOT_DOF

# The parts before the objects': sim_steps, gripper_open, keyframes_done, drops_spawned,
# last_drop_time; the robot's joints and velocities; the arm's joint target; the commanded pose.
SCALARS = ("sim_steps", "gripper_open", "keyframes_done", "drops_spawned", "last_drop_time")


class StateCodec:
    def __init__(self, task, models: dict):
        self.slices: dict[str, slice] = {}
        self._offset = 0
        self._add("scalars", len(SCALARS))
        self._add("robot_q", ROBOT_DOF)
        self._add("robot_qd", ROBOT_DOF)
        self._add("arm_target", ARM_JOINTS)
        self._add("target_pose", 7)
        for name in task.object_names:
            joints = len(models[name].joint_names)
            for part, size in (("pose", 7), ("velocity", 6), ("joint_q", joints), ("joint_qd", joints)):
                self._add(f"{name}/{part}", size)
            self._add(f"{name}/start", 3)
            self._add(f"{name}/rgba", 4)
        self._add("drops", (task.pouring.drops if task.pouring else 0) * 6)
        self.slices["size"] = slice(0, self._offset)

    def _add(self, key: str, size: int) -> None:
        self.slices[key] = slice(self._offset, self._offset + size)
        self._offset += size

    @property
    def size(self) -> int:
        return self.slices["size"].stop

    @property
    def layout(self) -> dict[str, tuple[int, int]]:
        """Where each named part sits in the vector: {name: (start, stop)}."""
        return {key: (part.start, part.stop) for key, part in self.slices.items()}

    def pack(self, parts: dict) -> np.ndarray:
        """The vector of ``parts`` (every named part but ``size``; ``drops`` may be left out)."""
        state = np.zeros(self.size)
        for key, values in parts.items():
            state[self.slices[key]] = values
        return state

    def unpack(self, state: np.ndarray) -> dict[str, np.ndarray]:
        """Every named part of ``state`` (a copy), ``scalars`` by their names too."""
        parts = {key: state[part].copy() for key, part in self.slices.items() if key != "size"}
        return parts | dict(zip(SCALARS, parts["scalars"]))
