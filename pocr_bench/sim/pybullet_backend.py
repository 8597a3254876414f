"""PyBullet backend: headless (DIRECT) physics and the tiny CPU renderer."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pybullet_data

from ..assets import AssetModel, write_urdf
from ..registry import BACKENDS
from .base import (
    ARM_JOINTS,
    DROP_MASS,
    DROP_RGBA,
    FINGER_OPEN,
    FLOOR_Z,
    HOME_ARM,
    TABLE_CENTRE,
    TABLE_HALF,
    TABLE_RGBA,
    Backend,
    drop_parking,
    object_parking,
)
from .camera import Camera

FINGERS = (9, 10)
GRASP_LINK = 11
FINGER_FORCE = 40.0
ARM_FORCES = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0]) * 2.0
PARK = np.array([6.0, 0.0, -0.74])


@BACKENDS.register("pybullet")
class PyBulletBackend(Backend):
    sim_hz = 240
    spawn_height = 0.001

    def __init__(
        self,
        models: dict[str, AssetModel],
        colors: dict[str, tuple],
        frictions: dict[str, float],
        camera: Camera,
        drops: int = 0,
        drop_radius: float = 0.006,
    ):
        self.client = pb.connect(pb.DIRECT)
        self.camera = camera
        self._build_world()
        self._load_robot()
        self.names = list(models)
        self._build_colors = dict(colors)
        self.bodies: dict[str, int] = {}
        self.joint_links: dict[str, list[int]] = {}
        self.link_index: dict[str, dict[str, int]] = {}
        self.primary_shapes: dict[str, list[tuple[int, int]]] = {}
        self._inertial: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for i, (name, model) in enumerate(models.items()):
            self._load_object(i, name, model, frictions[name], colors[name])
        self.drop_bodies = self._load_drops(drops, drop_radius)
        self._number_segmentation()
        self.view_matrix = pb.computeViewMatrix(
            camera.eye, camera.target, camera.up, physicsClientId=self.client
        )
        self.projection_matrix = pb.computeProjectionMatrixFOV(
            camera.fov_deg, 1.0, camera.near, camera.far, physicsClientId=self.client
        )
        self._open_all_joints()
        self.set_robot_state(np.r_[HOME_ARM, FINGER_OPEN, FINGER_OPEN], np.zeros(9))
        self.command_arm(HOME_ARM)
        self.command_gripper(True)
        self._pristine = pb.saveState(physicsClientId=self.client)

    def _build_world(self) -> None:
        """Physics settings, the floor and the table."""
        c = self.client
        pb.setTimeStep(1.0 / self.sim_hz, physicsClientId=c)
        pb.setGravity(0, 0, -9.81, physicsClientId=c)
        # Sorted contact pairs: the solver order must not depend on what an earlier episode touched.
        pb.setPhysicsEngineParameter(
            numSolverIterations=80, deterministicOverlappingPairs=1, physicsClientId=c
        )
        self.plane = pb.loadURDF(
            f"{pybullet_data.getDataPath()}/plane.urdf", [0, 0, FLOOR_Z], physicsClientId=c
        )
        table_shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=list(TABLE_HALF), physicsClientId=c)
        table_visual = pb.createVisualShape(
            pb.GEOM_BOX, halfExtents=list(TABLE_HALF), rgbaColor=list(TABLE_RGBA), physicsClientId=c
        )
        self.table = pb.createMultiBody(0, table_shape, table_visual, list(TABLE_CENTRE), physicsClientId=c)

    def _load_robot(self) -> None:
        """The Franka Panda of pybullet_data, fixed at the origin, with grippy fingers."""
        c = self.client
        self.robot = pb.loadURDF(
            f"{pybullet_data.getDataPath()}/franka_panda/panda.urdf",
            [0, 0, 0],
            useFixedBase=True,
            physicsClientId=c,
        )
        for link in FINGERS:
            pb.changeDynamics(self.robot, link, lateralFriction=1.5, spinningFriction=0.01, physicsClientId=c)
        info = [pb.getJointInfo(self.robot, j, physicsClientId=c) for j in range(ARM_JOINTS)]
        self._lower = [i[8] for i in info]
        self._upper = [i[9] for i in info]
        self._ranges = [u - low for low, u in zip(self._lower, self._upper)]

    def _load_object(self, index: int, name: str, model: AssetModel, friction: float, color) -> None:
        """One task object from its URDF, parked apart in free space until an episode places it
        (no contacts to carry over)."""
        c = self.client
        flags = pb.URDF_USE_INERTIA_FROM_FILE
        if model.joint_names:
            # A shut lid must rest on its box: PyBullet skips parent-child contacts by default.
            flags |= pb.URDF_USE_SELF_COLLISION | pb.URDF_USE_SELF_COLLISION_INCLUDE_PARENT
        body = pb.loadURDF(
            str(write_urdf(model, model.kind)),
            object_parking(index),
            useFixedBase=model.fixed_base,
            flags=flags,
            physicsClientId=c,
        )
        self.bodies[name] = body
        # PyBullet poses a base by its centre of mass; task frames are the URDF link frames.
        dynamics = pb.getDynamicsInfo(body, -1, physicsClientId=c)
        self._inertial[name] = (np.array(dynamics[3]), np.array(dynamics[4]))
        links = {"base": -1}
        for j in range(pb.getNumJoints(body, physicsClientId=c)):
            j_info = pb.getJointInfo(body, j, physicsClientId=c)
            links[j_info[12].decode()] = j
            # URDF joints come with a velocity motor that holds them; hinges must swing freely.
            pb.setJointMotorControl2(body, j, pb.VELOCITY_CONTROL, force=0, physicsClientId=c)
        self.link_index[name] = links
        self.joint_links[name] = [links[n] for n in model.joint_names]
        for link in [-1] + list(range(pb.getNumJoints(body, physicsClientId=c))):
            pb.changeDynamics(
                body,
                link,
                lateralFriction=friction,
                spinningFriction=0.002,
                rollingFriction=0.0005,
                physicsClientId=c,
            )
        # Sleep timers are not part of a saved state; bodies that never sleep replay exactly.
        pb.changeDynamics(body, -1, activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING, physicsClientId=c)
        self.primary_shapes[name] = self._primary_shapes(body, model)
        self.set_object_color(name, color)

    def _load_drops(self, count: int, radius: float) -> list[int]:
        """The water drops of a pouring task, waiting under the table until they are poured."""
        if not count:
            return []
        c = self.client
        shape = pb.createCollisionShape(pb.GEOM_SPHERE, radius=radius, physicsClientId=c)
        visual = pb.createVisualShape(
            pb.GEOM_SPHERE, radius=radius, rgbaColor=list(DROP_RGBA), physicsClientId=c
        )
        drops = []
        for i in range(count):
            drop = pb.createMultiBody(
                DROP_MASS, shape, visual, PARK + [0.05 * i, 0, radius], physicsClientId=c
            )
            pb.changeDynamics(
                drop, -1, activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING, physicsClientId=c
            )
            drops.append(drop)
        return drops

    def _number_segmentation(self) -> None:
        """Segmentation ids: task objects 1..n in task order, then the robot; everything else is 0."""
        self.robot_id = len(self.names) + 1
        max_body = pb.getNumBodies(physicsClientId=self.client) + 1
        self._seg_lut = np.zeros(max_body + 1, dtype=np.int32)
        for i, name in enumerate(self.names):
            self._seg_lut[self.bodies[name] + 1] = i + 1
        self._seg_lut[self.robot + 1] = self.robot_id

    def _open_all_joints(self):
        """Swing every hinge to its upper limit, where no link of an object touches another."""
        for name, links in self.joint_links.items():
            for link in links:
                upper = pb.getJointInfo(self.bodies[name], link, physicsClientId=self.client)[9]
                pb.resetJointState(self.bodies[name], link, upper, 0.0, physicsClientId=self.client)

    def _primary_shapes(self, body: int, model: AssetModel) -> list[tuple[int, int]]:
        """(link index, shape index) of visuals that take the object's colour."""
        shapes = []
        counters: dict[int, int] = {}
        links = self.link_index_of(body)
        for data in pb.getVisualShapeData(body, physicsClientId=self.client):
            link = data[1]
            index = counters.get(link, 0)
            counters[link] = index + 1
            link_model = model.link(links[link])
            if index < len(link_model.visuals) and link_model.visuals[index].primary:
                shapes.append((link, index))
        return shapes

    def link_index_of(self, body: int) -> dict[int, str]:
        names = {-1: "base"}
        for j in range(pb.getNumJoints(body, physicsClientId=self.client)):
            names[j] = pb.getJointInfo(body, j, physicsClientId=self.client)[12].decode()
        return names

    # ------------------------------------------------------------------------------- scene
    def restore_pristine(self) -> None:
        # Contact manifolds outlive restoreState and carry warm-start impulses into the next
        # episode; parking every body apart and running collision detection discards them.
        for i, name in enumerate(self.names):
            self.set_object_pose(name, object_parking(i), (0, 0, 0, 1))
        for i in range(len(self.drop_bodies)):
            self.set_drop(i, drop_parking(i), (0, 0, 0))
        self._open_all_joints()
        pb.performCollisionDetection(physicsClientId=self.client)
        # Saved states hold positions, velocities and contacts, not motor targets or colours.
        pb.restoreState(self._pristine, physicsClientId=self.client)
        self.command_arm(HOME_ARM)
        self.command_gripper(True)
        for name, rgba in self._build_colors.items():
            self.set_object_color(name, rgba)

    def step_physics(self) -> None:
        pb.stepSimulation(physicsClientId=self.client)

    def get_object_pose(self, name):
        com_pos, com_quat = pb.getBasePositionAndOrientation(self.bodies[name], physicsClientId=self.client)
        inv_pos, inv_quat = pb.invertTransform(*self._inertial[name])
        pos, quat = pb.multiplyTransforms(com_pos, com_quat, inv_pos, inv_quat)
        return np.array(pos), np.array(quat)

    def set_object_pose(self, name, pos, quat):
        com_pos, com_quat = pb.multiplyTransforms(list(pos), list(quat), *self._inertial[name])
        pb.resetBasePositionAndOrientation(self.bodies[name], com_pos, com_quat, physicsClientId=self.client)

    def get_object_velocity(self, name):
        lin, ang = pb.getBaseVelocity(self.bodies[name], physicsClientId=self.client)
        return np.array(lin), np.array(ang)

    def set_object_velocity(self, name, linear, angular):
        pb.resetBaseVelocity(self.bodies[name], list(linear), list(angular), physicsClientId=self.client)

    def get_link_pose(self, name, link):
        index = self.link_index[name][link]
        if index == -1:
            return self.get_object_pose(name)
        state = pb.getLinkState(
            self.bodies[name], index, computeForwardKinematics=True, physicsClientId=self.client
        )
        return np.array(state[4]), np.array(state[5])

    def get_joint_state(self, name):
        links = self.joint_links[name]
        if not links:
            return np.zeros(0), np.zeros(0)
        states = pb.getJointStates(self.bodies[name], links, physicsClientId=self.client)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def set_joint_state(self, name, positions, velocities):
        for link, q, qd in zip(self.joint_links[name], positions, velocities):
            pb.resetJointState(self.bodies[name], link, float(q), float(qd), physicsClientId=self.client)

    def set_object_color(self, name, rgba):
        for link, shape in self.primary_shapes[name]:
            pb.changeVisualShape(
                self.bodies[name], link, shapeIndex=shape, rgbaColor=list(rgba), physicsClientId=self.client
            )

    # ------------------------------------------------------------------------------- robot
    def get_robot_state(self):
        states = pb.getJointStates(
            self.robot, list(range(ARM_JOINTS)) + list(FINGERS), physicsClientId=self.client
        )
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def set_robot_state(self, positions, velocities):
        for j, q, qd in zip(list(range(ARM_JOINTS)) + list(FINGERS), positions, velocities):
            pb.resetJointState(self.robot, j, float(q), float(qd), physicsClientId=self.client)

    def ee_pose(self):
        state = pb.getLinkState(
            self.robot, GRASP_LINK, computeForwardKinematics=True, physicsClientId=self.client
        )
        return np.array(state[4]), np.array(state[5])

    def inverse_kinematics(self, pos, quat):
        solution = pb.calculateInverseKinematics(
            self.robot,
            GRASP_LINK,
            list(pos),
            list(quat),
            lowerLimits=self._lower,
            upperLimits=self._upper,
            jointRanges=self._ranges,
            restPoses=list(HOME_ARM),
            maxNumIterations=20,
            residualThreshold=1e-4,
            physicsClientId=self.client,
        )
        return np.array(solution[:ARM_JOINTS])

    def command_arm(self, arm_targets):
        pb.setJointMotorControlArray(
            self.robot,
            list(range(ARM_JOINTS)),
            pb.POSITION_CONTROL,
            targetPositions=list(arm_targets),
            forces=list(ARM_FORCES),
            positionGains=[0.3] * ARM_JOINTS,
            physicsClientId=self.client,
        )

    def command_gripper(self, open_: bool):
        target = FINGER_OPEN if open_ else 0.0
        pb.setJointMotorControlArray(
            self.robot,
            list(FINGERS),
            pb.POSITION_CONTROL,
            targetPositions=[target, target],
            forces=[FINGER_FORCE, FINGER_FORCE],
            physicsClientId=self.client,
        )

    def finger_contacts(self, name):
        body = self.bodies[name]
        touching = []
        for finger in FINGERS:
            points = pb.getContactPoints(self.robot, body, linkIndexA=finger, physicsClientId=self.client)
            touching.append(any(p[9] > 1e-3 for p in points))
        return touching[0], touching[1]

    # ------------------------------------------------------------------------------- drops
    def get_drop_positions(self):
        return np.array(
            [pb.getBasePositionAndOrientation(b, physicsClientId=self.client)[0] for b in self.drop_bodies]
        ).reshape(-1, 3)

    def get_drop_velocities(self):
        return np.array(
            [pb.getBaseVelocity(b, physicsClientId=self.client)[0] for b in self.drop_bodies]
        ).reshape(-1, 3)

    def set_drop(self, index, pos, velocity):
        body = self.drop_bodies[index]
        pb.resetBasePositionAndOrientation(body, list(pos), [0, 0, 0, 1], physicsClientId=self.client)
        pb.resetBaseVelocity(body, list(velocity), [0, 0, 0], physicsClientId=self.client)

    # ------------------------------------------------------------------------------- camera
    def render(self, size: int | None = None):
        size = size or self.camera.image_size
        _, _, rgba, _, seg = pb.getCameraImage(
            size,
            size,
            self.view_matrix,
            self.projection_matrix,
            renderer=pb.ER_TINY_RENDERER,
            physicsClientId=self.client,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(size, size, 4)[:, :, :3].copy()
        seg = np.asarray(seg, dtype=np.int32).reshape(size, size)
        return rgb, self._seg_lut[np.clip(seg, -1, len(self._seg_lut) - 2) + 1]

    def close(self):
        if self.client is not None and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = None
