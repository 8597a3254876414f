"""The task files as ManiSkill3 environments: ``gym.make("pocr_bench/PickUpCup-v0", ...)``.

Importing this module registers one environment per task file (``pick_up_cup`` becomes
``pocr_bench/PickUpCup-v0``). The scene is built by the same code as the SAPIEN keyframe
backend, through ManiSkill's builders, so ManiSkill's observation modes (state, rgb, depth,
segmentation), controllers and wrappers work as for its own tasks; the robot is ManiSkill's
Panda agent at the same place as in the keyframe env. A seed draws the same colours, placement
and joint positions as ``pocr_bench.make_env(task).reset(seed=seed)`` (the keyframe env
additionally re-draws a placement that hides an object from the camera). Success is the task
file's success conditions, evaluated by the same code as on the other backends.

    import gymnasium as gym, pocr_bench.sim.maniskill_envs
    env = gym.make("pocr_bench/PickUpCup-v0", obs_mode="rgb+segmentation", render_backend="cpu")
    obs, info = env.reset(seed=0)
    env.unwrapped.object_ids   # {ManiSkill segmentation id: "target_cup" | ... | "robot"}
"""

from __future__ import annotations

import math

import numpy as np

from ..assets import build_asset
from ..assets.model import centre_of
from ..task.spec import load_task, task_names
from .base import FINGER_OPEN, HOME_ARM, drop_parking, object_parking
from .camera import Camera
from .env import TaskQueries, apply_episode, sample_episode
from .gym_ids import NAMESPACE, camel_name
from .sapien_backend import FINGER_LINKS, PHYSX_BODY, PHYSX_SCENE, SapienBackend, SapienObjects
from .sapien_scene import (
    build_drop,
    build_object,
    build_table,
    look_at,
    pose,
    principal_point,
    segmentation_lookup,
)
from .vulkan import import_sapien

sapien = import_sapien()  # before ManiSkill: it sets the Vulkan driver and asset folder

import torch  # noqa: E402
from mani_skill.envs.sapien_env import BaseEnv  # noqa: E402
from mani_skill.sensors.camera import CameraConfig  # noqa: E402
from mani_skill.utils.registration import register_env  # noqa: E402
from mani_skill.utils.structs.types import SceneConfig, SimConfig  # noqa: E402

SIM_HZ = SapienBackend.sim_hz
CONTROL_HZ = 20
MAX_EPISODE_STEPS = 200


def env_id(task: str) -> str:
    return f"{NAMESPACE}/{camel_name(task)}-v0"


class _RawObjects(SapienObjects):
    """The task objects of a built ManiSkill scene, by their underlying SAPIEN handles."""

    def __init__(self, env: PocrTaskEnv):
        self.sapien = sapien
        self.scene = env.scene.sub_scenes[0]
        self.models = env.models
        self._articulated = {name for name, model in env.models.items() if model.joint_names}
        self.handles, self.links = {}, {}
        for name, built in env.built.items():
            raw = built._objs[0]
            self.handles[name] = raw
            self.links[name] = (
                {link.name: link for link in raw.get_links()} if name in self._articulated else {"base": raw}
            )
        self._materials = env.primary_materials
        robot = env.agent.robot
        self._finger_components = [
            {robot.find_link_by_name(n)._objs[0] for n in names} for names in FINGER_LINKS
        ]
        self.drops = [d._objs[0] for d in env.drops]
        self.sim_hz = SIM_HZ


class PocrTaskEnv(TaskQueries, BaseEnv):
    """One task file as a ManiSkill3 environment (CPU simulation, one scene)."""

    SUPPORTED_ROBOTS = ["panda"]
    task_name: str = ""

    def __init__(self, *args, robot_uids="panda", **kwargs):
        self.task = load_task(self.task_name)
        self.models = {o.name: build_asset(o.asset, o.color, o.params) for o in self.task.objects}
        self._centres = {name: centre_of(model) for name, model in self.models.items()}
        self._start = {name: np.zeros(3) for name in self.models}
        self.sim_steps, self.drops_spawned, self.last_drop_time = 0, 0, -1e9
        self.camera = Camera()
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    # ------------------------------------------------------------------------------ configuration
    @property
    def _default_sim_config(self):
        # The keyframe backend's physics settings (see SapienBackend).
        return SimConfig(
            sim_freq=SIM_HZ, control_freq=CONTROL_HZ, scene_config=SceneConfig(**PHYSX_SCENE, **PHYSX_BODY)
        )

    def _camera_config(self, uid: str, size: int) -> CameraConfig:
        """The keyframe env's front camera: same pose, field of view and pixel grid."""
        c = self.camera
        focal = size / 2 / math.tan(math.radians(c.fov_deg) / 2)
        cx, cy = principal_point(size)
        intrinsic = np.array([[focal, 0.0, cx], [0.0, focal, cy], [0.0, 0.0, 1.0]])
        return CameraConfig(
            uid,
            pose=pose(sapien, c.eye, look_at(c.eye, c.target, c.up)),
            width=size,
            height=size,
            intrinsic=intrinsic,
            near=c.near,
            far=c.far,
        )

    @property
    def _default_sensor_configs(self):
        return [self._camera_config("front", self.camera.image_size)]

    @property
    def _default_human_render_camera_configs(self):
        return self._camera_config("render_camera", 512)

    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose())

    def _load_scene(self, options: dict):
        build_table(sapien, self.scene)
        self.built, self.primary_materials = {}, {}
        for i, spec in enumerate(self.task.objects):
            built, _, materials = build_object(
                sapien, self.scene, spec.name, self.models[spec.name], spec.friction, object_parking(i)
            )
            self.built[spec.name], self.primary_materials[spec.name] = built, materials
        pouring = self.task.pouring
        self.drops = (
            [build_drop(sapien, self.scene, i, pouring.drop_radius) for i in range(pouring.drops)]
            if pouring
            else []
        )

    def _after_reconfigure(self, options):
        super()._after_reconfigure(options)
        self.sim = _RawObjects(self)

    # ------------------------------------------------------------------------------ episodes
    def reset(self, seed=None, options=None):
        self._requested_seed = seed
        return super().reset(seed=seed, options=options)

    def _initialize_episode(self, env_idx, options: dict):
        seed = getattr(self, "_requested_seed", None)
        if isinstance(seed, (list, tuple)):
            seed = seed[0]
        rng = np.random.default_rng(seed if seed is not None else int(self._episode_rng.randint(2**31)))
        sample = sample_episode(self.task, self.models, rng)
        backend = self.sim
        apply_episode(backend, self.task, sample, SapienBackend.spawn_height)
        # Unlike the keyframe env, no settling and no re-draw of a placement that hides an object
        # from the camera: ManiSkill's reset renders nothing before the first observation.
        self._start = {name: self.object_position(name) for name in self.task.object_names}
        for i in range(len(self.drops)):
            backend.set_drop(i, drop_parking(i), (0, 0, 0))
        self.sim_steps, self.drops_spawned, self.last_drop_time = 0, 0, -1e9
        self.agent.reset(np.r_[HOME_ARM, FINGER_OPEN, FINGER_OPEN].astype(np.float32))
        robot = self.agent.robot  # drives hold the home posture, hand open, until the first action
        robot.set_joint_drive_targets(robot.get_qpos(), robot.get_active_joints())

    def _after_simulation_step(self):
        self.sim_steps += 1
        if self.task.pouring is not None and self.sim_steps % 4 == 0:
            self._pour()

    # ------------------------------------------------------------------------------ task state
    @property
    def gripper_open(self) -> bool:
        # The commanded state, as in the keyframe env: fingers closed on a 6 cm cup stay wider
        # than half open, so the measured width would call a grasp open.
        return float(self.agent.robot.get_drive_targets()[0, -2:].sum()) > FINGER_OPEN

    @property
    def object_ids(self) -> dict[int, str]:
        """ManiSkill segmentation ids of every object's links and the robot's, by object name."""
        ids = {}
        for name, built in self.built.items():
            links = built.get_links() if self.models[name].joint_names else [built]
            for link in links:
                ids[int(link.per_scene_id[0])] = name
        for link in self.agent.robot.get_links():
            ids[int(link.per_scene_id[0])] = "robot"
        return ids

    def object_segmentation(self, segmentation) -> np.ndarray:
        """ManiSkill's segmentation image as the keyframe env's: 1..n task objects, n+1 robot, 0 else."""
        numbering = {name: i + 1 for i, name in enumerate(self.task.object_names)} | {
            "robot": len(self.task.object_names) + 1
        }
        lut = segmentation_lookup({scene_id: numbering[name] for scene_id, name in self.object_ids.items()})
        return lut[np.clip(np.asarray(segmentation).astype(np.int64), 0, len(lut) - 1)]

    def evaluate(self):
        conditions = self.evaluate_success()
        result = {"success": torch.tensor([all(conditions.values())], device=self.device)}
        for description, value in conditions.items():
            result[description] = torch.tensor([value], device=self.device)
        return result

    def _get_obs_extra(self, info: dict):
        return {}

    def compute_dense_reward(self, obs, action, info):
        return info["success"].float()

    def compute_normalized_dense_reward(self, obs, action, info):
        return self.compute_dense_reward(obs, action, info)


def _register_all():
    for task in task_names():
        name = camel_name(task) + "Env"
        cls = type(
            name,
            (PocrTaskEnv,),
            {"task_name": task, "__doc__": f"The `{task}` task file as a ManiSkill3 environment."},
        )
        register_env(env_id(task), max_episode_steps=MAX_EPISODE_STEPS)(cls)


_register_all()
