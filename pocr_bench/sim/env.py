"""The keyframe environment: one gymnasium env for every task file and every backend.

An action is the next keyframe — end-effector position, quaternion (xyzw) and gripper open
flag. ``step`` moves there along a ramped Cartesian path (IK at every control tick), lets the
arm settle, then opens or closes the gripper, all within a fixed step budget.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from ..assets import AssetModel, build_asset
from ..assets.model import centre_of
from ..errors import UsageError
from ..registry import BACKENDS
from ..task.spec import Placement, TaskFileError, TaskSpec, load_task
from ..task.success import evaluate
from . import gym_ids  # noqa: F401  (gymnasium ids of this environment, registered with it)
from .base import ARM_JOINTS, Backend
from .camera import Camera
from .geometry import angle_between, canonical, compose, quat_from_rpy, rotate, slerp, to_local
from .reach import reachable, waypoint_pose
from .state import StateCodec

RECORD_HZ = 20  # dense trajectory rate, as RLBench's demos
IK_EVERY = 4  # sim steps between IK solves (60 Hz at 240 Hz physics)
LINEAR_SPEED = 0.3  # m/s along the ramp
ANGULAR_SPEED = 1.2  # rad/s along the ramp
MIN_MOVE_S, MAX_MOVE_S = 0.4, 4.0
SETTLE_S = (0.1, 0.8)  # hold the target at least / at most this long
GRIPPER_S = (0.15, 0.6)
MIN_VISIBLE_FRACTION = 0.001  # an object hidden behind another at reset is re-placed
VISIBILITY_TRIES = 20
VISIBILITY_IMAGE_SIZE = 128
WORKSPACE_LOW = np.array([-0.3, -0.75, -0.05])
WORKSPACE_HIGH = np.array([1.05, 0.75, 1.2])
ACTION_LOW = np.array([-1, -1, -0.2, -1, -1, -1, -1, 0], dtype=np.float32)
ACTION_HIGH = np.array([1.2, 1, 1.2, 1, 1, 1, 1, 1], dtype=np.float32)


@dataclass
class DenseTrajectory:
    """States at RECORD_HZ while recording, plus the commanded keyframes' frame indices."""

    states: list[np.ndarray] = field(default_factory=list)
    ee_poses: list[np.ndarray] = field(default_factory=list)
    commanded_keyframes: list[int] = field(default_factory=list)
    gripper_changes: list[int] = field(default_factory=list)


def _min_jerk(s: float) -> float:
    return s * s * s * (10 - 15 * s + 6 * s * s)


@dataclass
class EpisodeSample:
    """What a seed decides: palette colours, (x, y, yaw) per object and initial joint positions;
    and how many placements were drawn and thrown away before it, the arm unable to reach them."""

    colors: dict[str, np.ndarray]
    placement: dict[str, tuple[float, float, float]]
    joints: dict[str, list[float]]
    redraws: int = 0


# RLBench's TaskEnvironment tries 40 placements before it gives up on a reset.
PLACEMENT_TRIES = 40


def sample_episode(task: TaskSpec, models: dict[str, AssetModel], rng: np.random.Generator) -> EpisodeSample:
    """One episode's randomization, drawn in a fixed order so every backend gets the same one.

    As RLBench does, a placement is drawn again until every expert waypoint is within the arm's
    reach (:mod:`pocr_bench.sim.reach`): a kinematic test, the same on every simulator."""
    colors = {}
    for palette in task.color_palettes:
        colors[palette.object] = np.array(palette.colors[rng.integers(len(palette.colors))])
    for redraws in range(PLACEMENT_TRIES):
        placement = _draw_placement(task, models, rng)
        if _expert_can_reach(task, placement):
            break
    else:
        raise TaskFileError(
            task.path or task.name,
            "placement",
            f"{PLACEMENT_TRIES} placements in a row put an expert waypoint out of the arm's reach: "
            "move the placement nearer the robot or narrow its yaw",
        )
    joints = {}
    for spec in task.objects:
        names = models[spec.name].joint_names
        if names:
            joints[spec.name] = [rng.uniform(*spec.joints.get(j, (0.0, 0.0))) for j in names]
    return EpisodeSample(colors, placement, joints, redraws)


def _draw_placement(task: TaskSpec, models, rng) -> dict[str, tuple[float, float, float]]:
    """Every object's world (x, y, yaw): drawn in the task's frame without overlap, then the
    whole task placed (RLBench's order)."""
    for _ in range(100):
        local = _sample_placement(task, models, rng)
        if local is not None:
            break
    else:
        raise TaskFileError(
            task.path or task.name,
            "spawn",
            "100 samples placed no objects without overlap: widen the spawn regions, shrink the objects "
            "or lower min_clearance",
        )
    if task.placement == Placement():  # the world's frame: no draw, so such a task's episodes stay
        return local
    where = task.placement
    x0, y0 = rng.uniform(*where.x), rng.uniform(*where.y)
    yaw0 = math.radians(rng.uniform(*where.yaw_deg))
    c, s = math.cos(yaw0), math.sin(yaw0)
    return {
        name: (x0 + c * x - s * y, y0 + s * x + c * y, _wrap(yaw0 + yaw))
        for name, (x, y, yaw) in local.items()
    }


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def _expert_can_reach(task: TaskSpec, placement: dict[str, tuple[float, float, float]]) -> bool:
    """Whether the arm reaches every expert waypoint, resolved against the objects as placed
    (their frames on the table; a waypoint in a link's frame is taken in its object's)."""

    def frame_pose(frame: str):
        if frame == "world":
            return np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0])
        x, y, yaw = placement[frame.partition("/")[0]]
        return np.array([x, y, 0.0]), quat_from_rpy((0.0, 0.0, yaw))

    return reachable([waypoint_pose(frame_pose, w) for w in task.expert])


def _sample_placement(task: TaskSpec, models: dict[str, AssetModel], rng):
    placed: dict[str, tuple[float, float, float]] = {}
    for spec in task.objects:
        radius = models[spec.name].footprint_radius
        for _ in range(200):
            x, y = rng.uniform(*spec.spawn.x), rng.uniform(*spec.spawn.y)
            yaw = math.radians(rng.uniform(*spec.spawn.yaw_deg))
            if _clear(task, models, placed, spec.name, x, y, radius):
                placed[spec.name] = (x, y, yaw)
                break
        else:
            return None
    for group in task.shuffle_groups:
        order = rng.permutation(len(group))
        spots = [placed[name][:2] for name in group]
        for name, k in zip(group, order):
            placed[name] = (*spots[k], placed[name][2])
        for name in group:
            others = {n: p for n, p in placed.items() if n != name}
            if not _clear(task, models, others, name, *placed[name][:2], models[name].footprint_radius):
                return None
    return placed


def _clear(task: TaskSpec, models, placed, name, x, y, radius) -> bool:
    for other, (ox, oy, _) in placed.items():
        if other == name or (_fixed(task, name) and _fixed(task, other)):
            continue  # two objects of a fixed layout sit where the task file puts them
        distance = math.hypot(x - ox, y - oy)
        if (
            distance < task.min_distance
            or distance - radius - models[other].footprint_radius < task.min_clearance
        ):
            return False
    return True


def _fixed(task: TaskSpec, name: str) -> bool:
    spawn = task.object(name).spawn
    return spawn.x[0] == spawn.x[1] and spawn.y[0] == spawn.y[1]


def apply_episode(backend, task: TaskSpec, sample: EpisodeSample, height: float) -> None:
    """Put a sampled episode into a scene: the drawn colours, every object at its drawn place and
    heading ``height`` above the table and at rest, and the drawn joint positions. The keyframe
    env and the ManiSkill3 envs both start their episodes with it."""
    for name, color in sample.colors.items():
        backend.set_object_color(name, color)
    for spec in task.objects:
        x, y, yaw = sample.placement[spec.name]
        backend.set_object_pose(spec.name, (x, y, height), quat_from_rpy((0.0, 0.0, yaw)))
        backend.set_object_velocity(spec.name, (0, 0, 0), (0, 0, 0))
        if spec.name in sample.joints:
            q = sample.joints[spec.name]
            backend.set_joint_state(spec.name, q, np.zeros(len(q)))


class TaskQueries:
    """The questions success conditions and pouring ask of a running task, answered from a
    backend's object poses: shared by the keyframe env and the ManiSkill3 envs.

    Expects ``task``, ``models``, ``sim`` (object poses, joints, contacts, drops), ``_centres``,
    ``_start``, ``sim_steps``, ``drops_spawned``, ``last_drop_time`` and ``gripper_open``.
    """

    # ------------------------------------------------------------------------------ pouring
    def _spout(self) -> tuple[np.ndarray, float]:
        pouring = self.task.pouring
        pos, quat = self.sim.get_object_pose(pouring.source)
        link, point = self.models[pouring.source].points[pouring.spout]
        tip = compose(*self.sim.get_link_pose(pouring.source, link), point, (0, 0, 0, 1))[0]
        tilt = math.degrees(math.acos(np.clip(rotate(quat, (0, 0, 1))[2], -1, 1)))
        return tip, tilt

    def _pour(self):
        pouring = self.task.pouring
        now = self.sim_steps / self.sim.sim_hz
        if self.drops_spawned >= pouring.drops or now - self.last_drop_time < pouring.interval_s:
            return
        tip, tilt = self._spout()
        if tilt < pouring.min_tilt_deg or not self.in_region(tip, pouring.target, above=True):
            return
        self.sim.set_drop(self.drops_spawned, tip + (0, 0, -0.012), (0, 0, -0.2))
        self.drops_spawned += 1
        self.last_drop_time = now

    def in_region(self, point, region_ref: str, above: bool = False) -> bool:
        """Whether a world point is inside a named region (``above``: anywhere over its footprint)."""
        name, region_name = region_ref.split("/")
        region = self.models[name].regions[region_name]
        pos, quat = self.sim.get_link_pose(name, region.link)
        return region.contains(to_local(pos, quat, point), above)

    def drops_in(self, region_ref: str) -> int:
        positions = self.sim.get_drop_positions()[: self.drops_spawned]
        return sum(self.in_region(p, region_ref) for p in positions)

    # ------------------------------------------------------------------------------ queries
    def object_position(self, name: str) -> np.ndarray:
        return self.sim.get_object_pose(name)[0]

    def object_centre(self, name: str) -> np.ndarray:
        pos, quat = self.sim.get_object_pose(name)
        return pos + rotate(quat, self._centres[name])

    def start_position(self, name: str) -> np.ndarray:
        return self._start[name]

    def joint_position(self, name: str, joint: str) -> float:
        index = self.models[name].joint_names.index(joint)
        return float(self.sim.get_joint_state(name)[0][index])

    def evaluate_success(self) -> dict[str, bool]:
        return evaluate(self)


class KeyframeEnv(TaskQueries, gym.Env):
    metadata = {"render_modes": ["rgb_array"]}

    def __init__(
        self,
        task: str | TaskSpec,
        backend: str = "pybullet",
        image_size: int = 128,
        camera: Camera | None = None,
        render_mode: str | None = None,
    ):
        """``render_mode``: gymnasium's; ``render()`` returns the camera's RGB frame either way."""
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise UsageError(
                f"render mode {render_mode!r} is not one of this environment's: "
                f"use {' or '.join(map(repr, self.metadata['render_modes']))} (or leave it out)"
            )
        self.render_mode = render_mode
        backend_class = BACKENDS.get(backend).target  # imported on demand: each simulator is a heavy import
        if not _is_integer(image_size) or not 16 <= image_size <= 1024:
            raise UsageError(
                f"image size {image_size!r} is out of range: use an integer in 16..1024 (e.g. 128)"
            )
        image_size = int(image_size)
        self.task = load_task(task)
        self.backend_name = backend
        self.models: dict[str, AssetModel] = {
            o.name: build_asset(o.asset, o.color, o.params) for o in self.task.objects
        }
        self._centres = {name: centre_of(model) for name, model in self.models.items()}
        self.camera = dataclasses.replace(camera or Camera(), image_size=image_size)
        pouring = self.task.pouring
        drops = pouring.drops if pouring else 0
        colors = {o.name: o.color for o in self.task.objects}
        frictions = {o.name: o.friction for o in self.task.objects}
        self.backend: Backend = backend_class(
            self.models, colors, frictions, self.camera, drops, pouring.drop_radius if pouring else 0.006
        )
        self.objects = {i + 1: name for i, name in enumerate(self.task.object_names)} | {
            self.backend.robot_id: "robot"
        }
        self.record_every = self.backend.sim_hz // RECORD_HZ
        size = image_size
        self.observation_space = gym.spaces.Dict(
            {
                "rgb": gym.spaces.Box(0, 255, (size, size, 3), np.uint8),
                "seg": gym.spaces.Box(0, len(self.objects), (size, size), np.int32),
                "proprio": gym.spaces.Box(-np.inf, np.inf, (8,), np.float32),
            }
        )
        self.action_space = gym.spaces.Box(ACTION_LOW, ACTION_HIGH, dtype=np.float32)
        self._codec = StateCodec(self.task, self.models)
        # False: observations hold the proprioception only, no camera frame, for a policy that
        # reads the simulator's state. Rendering moves nothing, so the episode is the same.
        self.observes_frames = True
        self._recording: DenseTrajectory | None = None
        self._reset_bookkeeping()
        # Where the episode stands, for gymnasium's rules: no step before a reset, after the
        # episode has ended, or after close.
        self._phase = "not reset"

    @property
    def sim(self) -> Backend:
        return self.backend

    # ------------------------------------------------------------------------------ episode
    def _reset_bookkeeping(self):
        self.sim_steps = 0
        self.keyframes_done = 0
        self.gripper_open = True
        self.drops_spawned = 0
        self.last_drop_time = -1e9
        self.failure: str | None = None
        self._start = {name: np.zeros(3) for name in self.task.object_names}
        self._colors = {o.name: np.array(o.color) for o in self.task.objects}
        self._target_pos, self._target_quat = self.backend.ee_pose()
        self._arm_target = self.backend.get_robot_state()[0][:ARM_JOINTS]

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.backend.restore_pristine()
        # Placements drawn and thrown away before this episode's: out of reach, or not in view.
        self.placement_redraws = 0
        for _ in range(VISIBILITY_TRIES):
            self._reset_bookkeeping()
            self.placement_redraws += self._sample_episode(self.np_random).redraws
            for _ in range(int(0.1 * self.backend.sim_hz)):
                self._tick()
            frame = self.backend.render(VISIBILITY_IMAGE_SIZE)
            if self._all_visible(frame[1]):
                break
            self.placement_redraws += 1
            self.backend.restore_pristine()
        else:
            raise TaskFileError(
                self.task.path or self.task.name,
                "spawn",
                f"no placement in {VISIBILITY_TRIES} tries showed every object to the camera: "
                "keep the spawn regions in view of the camera",
            )
        self._start = {name: self.object_position(name) for name in self.task.object_names}
        self.sim_steps = 0
        self._recording = None
        self._phase = "running"
        if self.observes_frames and self.camera.image_size == VISIBILITY_IMAGE_SIZE:
            # the check's frame is this observation
            return {"rgb": frame[0], "seg": frame[1], "proprio": self.proprio()}, self._info()
        return self.observe(), self._info()

    def _all_visible(self, seg: np.ndarray) -> bool:
        """Whether every task object covers at least MIN_VISIBLE_FRACTION of the image.

        Checked at a fixed resolution, so an episode does not depend on the image size asked for.
        """
        counts = np.bincount(seg.ravel(), minlength=len(self.objects) + 1)
        return bool(np.all(counts[1 : len(self.task.objects) + 1] >= MIN_VISIBLE_FRACTION * seg.size))

    def _sample_episode(self, rng: np.random.Generator) -> EpisodeSample:
        sample = sample_episode(self.task, self.models, rng)
        self._colors.update(sample.colors)
        apply_episode(self.backend, self.task, sample, self.backend.spawn_height)
        return sample

    # ------------------------------------------------------------------------------ stepping
    def step(self, action):
        if self._phase == "ended":
            raise gym.error.ResetNeeded(
                "the episode has ended (terminated or truncated): call reset() before step()"
            )
        info = self.execute(action)
        terminated = info["success"] or info["failure"] is not None
        truncated = not terminated and self.keyframes_done >= self.task.max_keyframes
        if terminated or truncated:
            self._phase = "ended"
        return self.observe(), float(info["success"]), terminated, truncated, info

    def _check_running(self) -> None:
        if self._phase == "closed":
            raise gym.error.ClosedEnvironmentError("the environment is closed: make a new one")
        if self._phase == "not reset":
            raise gym.error.ResetNeeded("call reset() (or reset_to()) before step()")

    def execute(self, action) -> dict:
        """Run one keyframe without rendering (collection renders afterwards, from states)."""
        self._check_running()
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (8,) or not np.all(np.isfinite(action)):
            raise ValueError(
                f"action: 8 finite numbers (xyz, quaternion xyzw, gripper_open), got shape {action.shape}: {action!r}"
            )
        goal_pos = np.clip(action[:3], ACTION_LOW[:3], ACTION_HIGH[:3])
        norm = np.linalg.norm(action[3:7])
        goal_quat = action[3:7] / norm if norm > 1e-6 else self._target_quat
        want_open = bool(action[7] >= 0.5)
        start_pos, start_quat = self._target_pos, self._target_quat
        duration = max(
            np.linalg.norm(goal_pos - start_pos) / LINEAR_SPEED,
            angle_between(start_quat, goal_quat) / ANGULAR_SPEED,
        )
        steps = int(np.clip(duration, MIN_MOVE_S, MAX_MOVE_S) * self.backend.sim_hz)
        for k in range(1, steps + 1):
            if self.failure:
                break
            if k % IK_EVERY == 0 or k == steps:
                s = _min_jerk(k / steps)
                self._command_pose(start_pos + s * (goal_pos - start_pos), slerp(start_quat, goal_quat, s))
            self._tick()
        self._target_pos, self._target_quat = goal_pos, goal_quat
        self._hold(SETTLE_S, lambda: np.abs(self.backend.get_robot_state()[1][:ARM_JOINTS]).max() < 0.02)
        self._mark_commanded()
        if want_open != self.gripper_open and not self.failure:
            self.gripper_open = want_open
            self.backend.command_gripper(want_open)
            self._mark_gripper_change()
            self._hold(GRIPPER_S, lambda: np.abs(self.backend.get_robot_state()[1][ARM_JOINTS:]).max() < 0.01)
        self.keyframes_done += 1
        return self._info(goal_pos, goal_quat)

    def _command_pose(self, pos, quat):
        self._arm_target = self.backend.inverse_kinematics(pos, quat)
        self.backend.command_arm(self._arm_target)

    def _hold(self, bounds, done):
        low, high = (int(b * self.backend.sim_hz) for b in bounds)
        for k in range(high):
            if self.failure or (k >= low and done()):
                return
            self._tick()

    def _tick(self):
        self.backend.step_physics()
        self.sim_steps += 1
        if self.task.pouring is not None and self.sim_steps % 4 == 0:
            self._pour()
        if self.sim_steps % self.record_every == 0:
            self._check_physics()
            if self._recording is not None:
                self._record()

    def _check_physics(self):
        q, qd = self.backend.get_robot_state()
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            self.failure = "physics: non-finite robot state"
            return
        for name in self.task.object_names:
            pos = self.object_position(name)
            if not np.all(np.isfinite(pos)):
                self.failure = f"physics: non-finite pose of {name}"
                return
            if np.any(pos < WORKSPACE_LOW) or np.any(pos > WORKSPACE_HIGH):
                self.failure = f"object left the workspace: {name}"
                return

    def get_object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        self._known(name)
        return self.backend.get_object_pose(name)

    def set_object_pose(self, name: str, xyz, quat_xyzw) -> None:
        self._known(name)
        xyz, quat_xyzw = _finite("xyz", xyz, (3,)), _finite("quat_xyzw", quat_xyzw, (4,))
        if np.linalg.norm(quat_xyzw) < 1e-6:
            raise ValueError(f"quat_xyzw: a rotation needs a nonzero quaternion, got {quat_xyzw!r}")
        self.backend.set_object_pose(name, xyz, quat_xyzw / np.linalg.norm(quat_xyzw))
        self.backend.set_object_velocity(name, (0, 0, 0), (0, 0, 0))

    def frame_pose(self, frame: str) -> tuple[np.ndarray, np.ndarray]:
        if frame == "world":
            return np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0])
        name, _, link = frame.partition("/")
        return self.backend.get_link_pose(name, link or "base")

    def _known(self, name: str):
        if name not in self.models:
            raise KeyError(f"unknown object {name!r}; objects: {', '.join(self.models)}")

    def _info(self, goal_pos=None, goal_quat=None) -> dict:
        conditions = self.evaluate_success()
        info = {
            "objects": dict(self.objects),
            "success": bool(all(conditions.values())) and self.failure is None,
            "conditions": conditions,
            "failure": self.failure,
            "keyframes": self.keyframes_done,
            "sim_steps": self.sim_steps,
        }
        if goal_pos is not None:
            pos, quat = self.backend.ee_pose()
            info["position_error_m"] = float(np.linalg.norm(pos - goal_pos))
            info["rotation_error_rad"] = angle_between(quat, goal_quat)
        if self.task.pouring is not None:
            info["drops_spawned"] = self.drops_spawned
        return info

    # ------------------------------------------------------------------------------ observing
    def proprio(self) -> np.ndarray:
        pos, quat = self.backend.ee_pose()
        q = self.backend.get_robot_state()[0]
        return np.concatenate([pos, canonical(quat), [q[ARM_JOINTS] + q[ARM_JOINTS + 1]]]).astype(np.float32)

    def observe(self) -> dict[str, np.ndarray]:
        if not self.observes_frames:
            return {"proprio": self.proprio()}
        rgb, seg = self.backend.render()
        return {"rgb": rgb, "seg": seg, "proprio": self.proprio()}

    def render(self):
        return self.backend.render()[0]

    # ------------------------------------------------------------------------------ state
    @property
    def state_size(self) -> int:
        return self._codec.size

    def state_slice(self, key: str) -> slice:
        return self._codec.slices[key]

    @property
    def state_layout(self) -> dict[str, tuple[int, int]]:
        """Where each named part sits in the state vector: {name: (start, stop)}."""
        return self._codec.layout

    def get_state(self) -> np.ndarray:
        """The whole simulation as one vector (:class:`~pocr_bench.sim.state.StateCodec`)."""
        backend = self.backend
        scalars = [
            self.sim_steps,
            self.gripper_open,
            self.keyframes_done,
            self.drops_spawned,
            self.last_drop_time,
        ]
        robot_q, robot_qd = backend.get_robot_state()
        parts = {
            "scalars": scalars,
            "robot_q": robot_q,
            "robot_qd": robot_qd,
            "arm_target": self._arm_target,
            "target_pose": np.r_[self._target_pos, self._target_quat],
        }
        for name in self.task.object_names:
            pos, quat = backend.get_object_pose(name)
            joint_q, joint_qd = backend.get_joint_state(name)
            parts |= {
                f"{name}/pose": np.r_[pos, quat],
                f"{name}/velocity": np.r_[backend.get_object_velocity(name)],
                f"{name}/joint_q": joint_q,
                f"{name}/joint_qd": joint_qd,
                f"{name}/start": self._start[name],
                f"{name}/rgba": self._colors[name],
            }
        if self.task.pouring:
            parts["drops"] = np.hstack([backend.get_drop_positions(), backend.get_drop_velocities()]).ravel()
        return self._codec.pack(parts)

    def reset_to(self, state) -> dict[str, np.ndarray]:
        """Put the simulation in a state from :meth:`get_state`; returns the observation there."""
        if self._phase == "closed":
            raise gym.error.ClosedEnvironmentError("the environment is closed: make a new one")
        parts = self._codec.unpack(_finite("state", state, (self.state_size,)))
        self.sim_steps, self.gripper_open = int(parts["sim_steps"]), bool(parts["gripper_open"])
        self.keyframes_done, self.drops_spawned = int(parts["keyframes_done"]), int(parts["drops_spawned"])
        self.last_drop_time, self.failure = float(parts["last_drop_time"]), None
        self.backend.set_robot_state(parts["robot_q"], parts["robot_qd"])
        self._arm_target = parts["arm_target"]
        self.backend.command_arm(self._arm_target)
        self.backend.command_gripper(self.gripper_open)
        self._target_pos, self._target_quat = parts["target_pose"][:3], parts["target_pose"][3:]
        for name in self.task.object_names:
            pose, velocity = parts[f"{name}/pose"], parts[f"{name}/velocity"]
            self.backend.set_object_pose(name, pose[:3], pose[3:])
            self.backend.set_object_velocity(name, velocity[:3], velocity[3:])
            if self.models[name].joint_names:
                self.backend.set_joint_state(name, parts[f"{name}/joint_q"], parts[f"{name}/joint_qd"])
            self._start[name], self._colors[name] = parts[f"{name}/start"], parts[f"{name}/rgba"]
            self.backend.set_object_color(name, self._colors[name])
        if self.task.pouring:
            for i, row in enumerate(parts["drops"].reshape(-1, 6)):
                self.backend.set_drop(i, row[:3], row[3:])
        self._phase = "running"
        return self.observe()

    # ------------------------------------------------------------------------------ recording
    def start_recording(self) -> None:
        """Record the dense trajectory from now until :meth:`stop_recording` (a reset stops it)."""
        self._recording = DenseTrajectory()
        self._record()

    def stop_recording(self) -> DenseTrajectory:
        recording, self._recording = self._recording, None
        return recording

    def _record(self):
        self._recording.states.append(self.get_state())
        pos, quat = self.backend.ee_pose()
        self._recording.ee_poses.append(np.r_[pos, canonical(quat)])

    def _mark_commanded(self):
        if self._recording is not None:
            self._recording.commanded_keyframes.append(len(self._recording.states) - 1)

    def _mark_gripper_change(self):
        if self._recording is not None:
            self._recording.gripper_changes.append(len(self._recording.states))

    def close(self):
        if self._phase != "closed":  # a second close is harmless, as in gymnasium
            self._phase = "closed"
            self.backend.close()


def _is_integer(value) -> bool:
    """An int or an integer-like value such as numpy's (not a bool)."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _finite(argument: str, value, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as float64 of ``shape`` with every entry finite, else a ValueError naming it."""
    array = np.asarray(value, dtype=np.float64)
    if array.shape != shape:
        raise ValueError(f"{argument}: expected shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{argument}: every entry must be finite, got {array!r}")
    return array
