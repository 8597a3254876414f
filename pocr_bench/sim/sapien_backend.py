"""SAPIEN 3 backend: PhysX on the CPU and SAPIEN's Vulkan renderer (lavapipe without a GPU).

The scene is the PyBullet one rebuilt from the same asset models: the table, the Panda (the
URDF that ships in ManiSkill's wheel, kinematically identical to PyBullet's), the task objects
and the water drops. Inverse kinematics is damped least squares on SAPIEN's Pinocchio model.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..assets import AssetModel, write_urdf
from ..assets.urdf import link_inertia
from ..errors import UsageError
from ..registry import BACKENDS
from . import vulkan
from .base import ARM_JOINTS, FINGER_OPEN, HOME_ARM, Backend, drop_parking, object_parking
from .camera import Camera
from .geometry import compose, quat_conjugate, quat_multiply, quat_to_matrix, rotation_vector
from .sapien_scene import (
    build_drop,
    build_object,
    build_table,
    look_at,
    pose,
    principal_point,
    segmentation_lookup,
    xyzw,
)
from .vulkan import import_sapien

GRASP_OFFSET = (0.0, 0.0, 0.105)  # grasp target in the hand frame, as PyBullet's panda_grasptarget
HAND_LINK = "panda_hand"
FINGER_LINKS = (("panda_leftfinger", "panda_leftfinger_pad"), ("panda_rightfinger", "panda_rightfinger_pad"))
FINGER_FORCE = 40.0
# Mass-normalised (acceleration) drives: every joint tracks like a critically damped
# oscillator at 200 rad/s whatever the inertia it moves, close to PyBullet's stiff motors.
ARM_STIFFNESS, ARM_DAMPING, ARM_FORCE = 4.0e4, 400.0, 200.0
# Stiff enough to close in about 0.2 s (as on PyBullet); the force limit is the grip force.
FINGER_STIFFNESS, FINGER_DAMPING = 2000.0, 20.0
IK_ITERATIONS = 20
IK_DAMPING = 0.05
IK_REST_GAIN = 0.2  # per iteration, in the exact null space: never moves the hand (to first order)
IK_TOLERANCE_M, IK_TOLERANCE_RAD = 1e-4, 1e-3
CONTACT_IMPULSE = 1e-3 / 240  # PyBullet's 1 mN normal-force threshold over one step
SOLVER_ITERATIONS = 40


def panda_urdf() -> Path:
    import mani_skill  # noqa: PLC0415 (after import_sapien(): ManiSkill loads SAPIEN)

    return Path(mani_skill.__file__).parent / "assets" / "robots" / "panda" / "panda_v2.urdf"


class SapienObjects:
    """Reading and moving the task objects of a SAPIEN scene: shared by the keyframe backend
    and the ManiSkill3 environments, which build the same objects with ManiSkill's builders.

    Expects ``scene`` (a sapien.Scene), ``models``, ``handles`` (an Entity per rigid object, a
    PhysxArticulation per hinged one), ``links``, ``_articulated``, ``_materials``,
    ``_finger_components`` and ``drops``.
    """

    def get_object_pose(self, name):
        p = self.handles[name].get_root_pose() if name in self._articulated else self.handles[name].get_pose()
        return np.asarray(p.p, dtype=np.float64), xyzw(p.q)

    def set_object_pose(self, name, pos, quat):
        target = pose(self.sapien, pos, quat)
        if name in self._articulated:
            self.handles[name].set_root_pose(target)
        else:
            self.handles[name].set_pose(target)

    def _body(self, name):
        if name in self._articulated:
            return self.handles[name].get_links()[0]
        return self.handles[name].find_component_by_type(self.sapien.physx.PhysxRigidBodyComponent)

    def get_object_velocity(self, name):
        if self.models[name].fixed_base:
            return np.zeros(3), np.zeros(3)
        body = self._body(name)
        return np.asarray(body.get_linear_velocity(), dtype=np.float64), np.asarray(
            body.get_angular_velocity(), dtype=np.float64
        )

    def set_object_velocity(self, name, linear, angular):
        if self.models[name].fixed_base:
            return  # kinematic or fixed: nothing moves it but a pose
        body = self._body(name)
        body.set_linear_velocity([float(v) for v in linear])
        body.set_angular_velocity([float(v) for v in angular])

    def get_link_pose(self, name, link):
        if link == "base":
            return self.get_object_pose(name)
        p = self.links[name][link].get_entity_pose()
        return np.asarray(p.p, dtype=np.float64), xyzw(p.q)

    def get_joint_state(self, name):
        if name not in self._articulated:
            return np.zeros(0), np.zeros(0)
        articulation = self.handles[name]
        return np.asarray(articulation.get_qpos(), dtype=np.float64), np.asarray(
            articulation.get_qvel(), dtype=np.float64
        )

    def set_joint_state(self, name, positions, velocities):
        articulation = self.handles[name]
        articulation.set_qpos(np.asarray(positions, dtype=np.float32))
        articulation.set_qvel(np.asarray(velocities, dtype=np.float32))

    def set_object_color(self, name, rgba):
        for material in self._materials[name]:
            material.set_base_color([float(c) for c in rgba])

    def finger_contacts(self, name):
        own = {link for link in self.links[name].values()}
        own = {self._body(name)} if name not in self._articulated else own
        touching = [False, False]
        for contact in self.scene.get_contacts():
            a, b = contact.bodies
            for side, finger in enumerate(self._finger_components):
                if (a in finger and b in own) or (b in finger and a in own):
                    if sum(np.linalg.norm(point.impulse) for point in contact.points) > CONTACT_IMPULSE:
                        touching[side] = True
        return touching[0], touching[1]

    # ------------------------------------------------------------------------------- drops
    def get_drop_positions(self):
        return np.array([d.get_pose().p for d in self.drops], dtype=np.float64).reshape(-1, 3)

    def get_drop_velocities(self):
        return np.array(
            [
                d.find_component_by_type(self.sapien.physx.PhysxRigidBodyComponent).get_linear_velocity()
                for d in self.drops
            ],
            dtype=np.float64,
        ).reshape(-1, 3)

    def set_drop(self, index, pos, velocity):
        drop = self.drops[index]
        drop.set_pose(self.sapien.Pose([float(v) for v in pos]))
        body = drop.find_component_by_type(self.sapien.physx.PhysxRigidBodyComponent)
        body.set_linear_velocity([float(v) for v in velocity])
        body.set_angular_velocity([0.0, 0.0, 0.0])


# Bodies never sleep and the solver does not depend on the order bodies were touched in: same
# seed, same episode. Without persistent contact manifolds a flat face resting on the table is
# held at its rim; PCM reduces it to four inner points, which tips the watering can (centre of
# mass near its rim) over. PGS, because under TGS the fingers of a closed gripper report a
# creeping velocity and a grasp never reads as settled. The ManiSkill envs use the same settings.
PHYSX_SCENE = dict(enable_enhanced_determinism=True, enable_pcm=False, enable_tgs=False)
PHYSX_BODY = dict(
    solver_position_iterations=SOLVER_ITERATIONS, solver_velocity_iterations=1, sleep_threshold=0.0
)


@BACKENDS.register("sapien")
class SapienBackend(SapienObjects, Backend):
    sim_hz = 240
    # PhysX rests shapes at zero separation; a 1 mm drop tips the watering can (its centre of
    # mass sits 5 mm inside its rim) over on some seeds.
    spawn_height = 0.0

    def __init__(
        self,
        models: dict[str, AssetModel],
        colors: dict[str, tuple],
        frictions: dict[str, float],
        camera: Camera,
        drops: int = 0,
        drop_radius: float = 0.006,
    ):
        sapien = import_sapien()
        self.sapien = sapien
        self.camera = camera
        try:
            sapien.render.RenderSystem()
        except RuntimeError as error:
            raise UsageError(
                f"SAPIEN found no usable Vulkan driver ({str(error).strip().splitlines()[0]}): {vulkan.HOW_TO_INSTALL}"
            ) from None
        self.models = models
        self.names = list(models)
        self._build_colors = dict(colors)
        self._frictions = dict(frictions)
        self._drop_count, self._drop_radius = drops, drop_radius
        self._articulated = {name for name, model in models.items() if model.joint_names}
        # Segmentation ids: task objects 1..n in task order, then the robot; everything else is 0.
        self.robot_id = len(self.names) + 1
        self._camera_pose = pose(sapien, camera.eye, look_at(camera.eye, camera.target, camera.up))
        # The models do not change: their mesh files are written (and hashed) once, not per scene.
        self._mesh_folders = {name: write_urdf(model, model.kind).parent for name, model in models.items()}
        # Nor do their inertias, or the robot: a scene is built per episode, and parsing the
        # Panda's URDF and fitting the objects' inertia boxes were two thirds of a build.
        self._inertias = {
            name: {link.name: link_inertia(link) for link in model.links} for name, model in models.items()
        }
        self._robot_builder = None
        self.scene = None
        self._build_scene()
        self._park_everything()

    def _build_scene(self) -> None:
        sapien = self.sapien
        # Global PhysX defaults, read when a scene is made: set for every scene, so another
        # SAPIEN user in the process (a ManiSkill env) cannot change ours.
        sapien.physx.set_scene_config(**PHYSX_SCENE)
        sapien.physx.set_body_config(**PHYSX_BODY)
        scene = sapien.Scene()
        scene.set_timestep(1.0 / self.sim_hz)
        scene.set_ambient_light([0.45, 0.45, 0.45])
        scene.add_directional_light([0.3, 0.4, -1.0], [0.7, 0.7, 0.7], shadow=False)
        self.scene, self._stepped = scene, False
        self.table, self.floor = build_table(sapien, scene)

        self._build_robot(scene)

        self.handles, self.links, self._materials = {}, {}, {}
        for name, model in self.models.items():
            self.handles[name], self.links[name], self._materials[name] = build_object(
                sapien,
                scene,
                name,
                model,
                self._frictions[name],
                object_parking(len(self.handles)),
                self._mesh_folders[name],
                self._inertias[name],
            )
        self.drops = [build_drop(sapien, scene, i, self._drop_radius) for i in range(self._drop_count)]

        entities = [
            (i + 1, getattr(link, "entity", link))
            for i, name in enumerate(self.names)
            for link in self.links[name].values()
        ]
        entities += [(self.robot_id, link.entity) for link in self.robot.get_links()]
        self._seg_lut = segmentation_lookup(
            {entity.per_scene_id: object_id for object_id, entity in entities}
        )
        self._cameras: dict[int, object] = {}

    def _build_robot(self, scene) -> None:
        """The Panda in ``scene`` (its URDF parsed once per backend), with its drives and fingers' friction."""
        sapien = self.sapien
        if self._robot_builder is None:
            loader = scene.create_urdf_loader()
            loader.fix_root_link = True
            self._robot_builder = loader.load_file_as_articulation_builder(str(panda_urdf()))
        self.robot = self._robot_builder.set_scene(scene).build()
        self.robot.set_root_pose(sapien.Pose())
        self.joints = self.robot.get_active_joints()
        finger_material = scene.create_physical_material(1.5, 1.5, 0.0)
        self.robot_links = {link.name: link for link in self.robot.get_links()}
        for link in self.robot.get_links():
            # Gravity-compensated arm, as a torque-controlled Panda holds itself up.
            link.disable_gravity = True
            if any(link.name in names for names in FINGER_LINKS):
                for shape in link.get_collision_shapes():
                    shape.set_physical_material(finger_material)
        for joint in self.joints[:ARM_JOINTS]:
            joint.set_drive_property(ARM_STIFFNESS, ARM_DAMPING, ARM_FORCE, "acceleration")
        for joint in self.joints[ARM_JOINTS:]:
            joint.set_drive_property(FINGER_STIFFNESS, FINGER_DAMPING, FINGER_FORCE, "force")
        self._finger_components = [{self.robot_links[n] for n in names} for names in FINGER_LINKS]
        self._pinocchio = self.robot.create_pinocchio_model()
        self._hand_index = [link.name for link in self.robot.get_links()].index(HAND_LINK)
        self._lower, self._upper = self.robot.get_qlimits()[:, 0], self.robot.get_qlimits()[:, 1]

    # ------------------------------------------------------------------------------- scene
    def restore_pristine(self) -> None:
        # A fresh PhysX scene per episode (10-15 ms): restoring poses and joint states, or
        # even PhysX's own packed state, leaves solver and contact-pair history behind, and an
        # episode after another then drifts by ~1e-5 once contacts start, which grasps amplify.
        # A scene not stepped since it was built has no such history: parking it again (which
        # resets everything a setter can change) makes it pristine, so the scene built with the
        # backend serves the first episode.
        if self._stepped:
            self._build_scene()
        self._park_everything()

    def _park_everything(self) -> None:
        for i, name in enumerate(self.names):
            self.set_object_pose(name, object_parking(i), (0, 0, 0, 1))
            self.set_object_velocity(name, (0, 0, 0), (0, 0, 0))
            if name in self._articulated:
                upper = [j.get_limits()[0][1] for j in self.handles[name].get_active_joints()]
                self.set_joint_state(name, upper, np.zeros(len(upper)))
        for i in range(len(self.drops)):
            self.set_drop(i, drop_parking(i), (0, 0, 0))
        self.set_robot_state(np.r_[HOME_ARM, FINGER_OPEN, FINGER_OPEN], np.zeros(9))
        self.command_arm(HOME_ARM)
        self.command_gripper(True)
        for name, rgba in self._build_colors.items():
            self.set_object_color(name, rgba)

    def step_physics(self) -> None:
        self.scene.step()
        self._stepped = True

    # ------------------------------------------------------------------------------- robot
    def get_robot_state(self):
        return np.asarray(self.robot.get_qpos(), dtype=np.float64), np.asarray(
            self.robot.get_qvel(), dtype=np.float64
        )

    def set_robot_state(self, positions, velocities):
        self.robot.set_qpos(np.asarray(positions, dtype=np.float32))
        self.robot.set_qvel(np.asarray(velocities, dtype=np.float32))

    def ee_pose(self):
        hand = self.robot_links[HAND_LINK].get_entity_pose()
        return compose(hand.p, xyzw(hand.q), GRASP_OFFSET, (0, 0, 0, 1))

    def inverse_kinematics(self, pos, quat):
        """Damped least squares from the current joints on SAPIEN's Pinocchio model of the arm,
        with a pull towards the home posture in the null space at every iteration (as PyBullet's
        solver's rest pose).

        Why the projector is the exact one, ``I - pinv(J) J``, and not the damped inverse's:
        the damped projector leaks the pull into the hand's motion, and a pull made only once
        lets the arm's posture drift from PyBullet's over an episode (reports/collect.md). The
        rotations are plain quaternion arithmetic: scipy's Rotation objects cost more than the
        rest of an iteration."""
        hand_pos, hand_quat = compose(pos, quat, [-v for v in GRASP_OFFSET], (0, 0, 0, 1))
        q = np.asarray(self.robot.get_qpos(), dtype=np.float64)
        lower, upper = self._lower[:ARM_JOINTS], self._upper[:ARM_JOINTS]
        damping = IK_DAMPING**2 * np.eye(6)
        for _ in range(IK_ITERATIONS):
            self._pinocchio.compute_forward_kinematics(q)
            hand = self._pinocchio.get_link_pose(self._hand_index)
            current = xyzw(hand.q)
            error = np.concatenate(
                [hand_pos - hand.p, rotation_vector(quat_multiply(hand_quat, quat_conjugate(current)))]
            )
            if np.linalg.norm(error[:3]) < IK_TOLERANCE_M and np.linalg.norm(error[3:]) < IK_TOLERANCE_RAD:
                break
            local = self._pinocchio.compute_single_link_local_jacobian(q, self._hand_index)[:, :ARM_JOINTS]
            matrix = quat_to_matrix(current)
            jacobian = np.vstack([matrix @ local[:3], matrix @ local[3:]])
            step = jacobian.T @ np.linalg.solve(jacobian @ jacobian.T + damping, error)
            null_space = np.eye(ARM_JOINTS) - np.linalg.pinv(jacobian) @ jacobian
            step += null_space @ (IK_REST_GAIN * (HOME_ARM - q[:ARM_JOINTS]))
            q[:ARM_JOINTS] = np.clip(q[:ARM_JOINTS] + step, lower, upper)
        return q[:ARM_JOINTS].copy()

    def command_arm(self, arm_targets):
        for joint, target in zip(self.joints[:ARM_JOINTS], arm_targets):
            joint.set_drive_target(float(target))

    def command_gripper(self, open_: bool):
        target = FINGER_OPEN if open_ else 0.0
        for joint in self.joints[ARM_JOINTS:]:
            joint.set_drive_target(target)

    # ------------------------------------------------------------------------------- camera
    def render_camera(self, size: int):
        """The scene's camera component for ``size``² pictures (made on first use)."""
        if size not in self._cameras:
            sapien = self.sapien
            # The shader pack is global and ManiSkill switches it: ask for the one whose
            # "Segmentation" picture this backend reads.
            sapien.render.set_camera_shader_dir("default")
            sapien.render.set_picture_format("Color", "r32g32b32a32sfloat")
            entity = sapien.Entity()
            component = sapien.render.RenderCameraComponent(size, size)
            component.set_fovy(np.deg2rad(self.camera.fov_deg))
            component.set_principal_point(*principal_point(size))
            component.near, component.far = self.camera.near, self.camera.far
            entity.add_component(component)
            entity.set_pose(self._camera_pose)
            self.scene.add_entity(entity)
            self._cameras[size] = component
        return self._cameras[size]

    def render(self, size: int | None = None):
        camera = self.render_camera(size or self.camera.image_size)
        self.scene.update_render()
        camera.take_picture()
        rgb = (np.clip(camera.get_picture("Color")[:, :, :3], 0, 1) * 255 + 0.5).astype(np.uint8)
        ids = camera.get_picture("Segmentation")[:, :, 1].astype(np.int64)
        return rgb, self._seg_lut[np.clip(ids, 0, len(self._seg_lut) - 1)]

    def close(self):
        self.scene = None
