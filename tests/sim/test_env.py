"""The environment contract, checked on every task file."""

import math

import gymnasium as gym
import numpy as np
import pybullet as pb
import pytest

import pocr_bench
from pocr_bench.errors import UsageError
from pocr_bench.sim.geometry import angle_between, compose, quat_from_rpy
from pocr_bench.task.spec import tasks_dir

from ..conftest import TASKS


@pytest.mark.parametrize("task", TASKS)
def test_observation_contract(env_factory, task):
    env = env_factory(task)
    obs, info = env.reset(seed=0)
    assert obs["rgb"].shape == (64, 64, 3) and obs["rgb"].dtype == np.uint8
    assert obs["seg"].shape == (64, 64) and obs["seg"].dtype == np.int32
    assert obs["proprio"].shape == (8,) and obs["proprio"].dtype == np.float32
    assert set(info["objects"].values()) == set(env.task.object_names) | {"robot"}
    assert env.observation_space.contains(obs)
    assert not info["success"]


@pytest.mark.parametrize("task", TASKS)
def test_seeded_reset_repeats_exactly(env_factory, task):
    env = env_factory(task)
    first, _ = env.reset(seed=3)
    state = env.get_state()
    env.reset(seed=4)
    env.step(pocr_bench.expert_actions(env)[0])  # something in between must not leak
    again, _ = env.reset(seed=3)
    np.testing.assert_array_equal(first["rgb"], again["rgb"])
    np.testing.assert_array_equal(first["seg"], again["seg"])
    np.testing.assert_array_equal(state, env.get_state())
    other, _ = env.reset(seed=5)
    assert not np.array_equal(state, env.get_state())


def _expert_episode(env, seed):
    env.reset(seed=seed)
    for action in pocr_bench.expert_actions(env):
        *_, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    return env.get_state()


@pytest.mark.parametrize("task", TASKS)
def test_same_seed_same_episode_whatever_ran_before(env_factory, task):
    env = env_factory(task)
    first = _expert_episode(env, 11)
    _expert_episode(env, 12)  # a different episode in between must leave no trace
    again = _expert_episode(env, 11)
    if env.task.pouring is None:
        np.testing.assert_array_equal(first, again)
        return
    # Known limit: poured drops (2 g spheres bouncing in the pot) replay to within 0.1 mm, not
    # bit for bit; everything else, and how many drops landed, must match exactly.
    drops = env.state_slice("drops")
    rest = np.ones(env.state_size, dtype=bool)
    rest[drops] = False
    np.testing.assert_array_equal(first[rest], again[rest])
    np.testing.assert_allclose(first[drops], again[drops], rtol=0, atol=1e-4)


@pytest.mark.parametrize("task", TASKS)
def test_state_round_trip(env_factory, task):
    env = env_factory(task)
    env.reset(seed=1)
    env.step(pocr_bench.expert_actions(env)[0])
    state = env.get_state()
    obs = env.observe()
    env.reset(seed=2)
    restored = env.reset_to(state)
    # PyBullet keeps base poses in single precision: a pose read back differs by < 1e-7.
    np.testing.assert_allclose(env.get_state(), state, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(restored["rgb"], obs["rgb"])
    np.testing.assert_array_equal(restored["seg"], obs["seg"])


@pytest.mark.parametrize("task", TASKS)
def test_every_object_visible_at_reset(env_factory, task):
    env = env_factory(task, image_size=128)
    for seed in range(5):
        obs, info = env.reset(seed=seed)
        for object_id, name in info["objects"].items():
            pixels = int((obs["seg"] == object_id).sum())
            assert pixels >= 15, f"{name} shows {pixels} pixels at seed {seed}"


@pytest.mark.parametrize("task", TASKS)
def test_expert_succeeds_on_a_few_seeds(env_factory, task):
    env = env_factory(task)
    for seed in range(3):
        env.reset(seed=seed)
        for action in pocr_bench.expert_actions(env):
            obs, reward, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        assert info["success"], f"seed {seed}: {info['conditions']} {info['failure']}"
        assert terminated and reward == 1.0


@pytest.mark.slow
@pytest.mark.parametrize("task", TASKS)
def test_holding_still_or_random_keyframes_do_not_succeed(env_factory, task):
    env = env_factory(task)
    rng = np.random.default_rng(0)
    successes = {"hold": 0, "random": 0}
    for episode in range(20):
        obs, _ = env.reset(seed=1000 + episode)
        hold = np.r_[obs["proprio"][:7], 1.0]
        for k in range(env.task.max_keyframes):
            if episode % 2 == 0:
                action = hold
            else:
                rpy = (math.pi + rng.normal(0, 0.3), rng.normal(0, 0.3), rng.uniform(-math.pi, math.pi))
                action = np.r_[
                    rng.uniform((0.3, -0.3, 0.02), (0.7, 0.3, 0.4)), quat_from_rpy(rpy), rng.integers(2)
                ]
            _, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        successes["hold" if episode % 2 == 0 else "random"] += info["success"]
    # Holding still never succeeds. A random keyframe may: a sweep through the lid can shut a
    # laptop (SAPIEN: 2 of 10), so the bound is that most do not.
    assert successes["hold"] == 0 and successes["random"] <= 3, successes


def test_physics_blow_up_ends_the_episode_without_success(env_factory):
    env = env_factory("pick_up_cup")
    obs, _ = env.reset(seed=0)
    env.set_object_pose("target_cup", (3.0, 0.0, 0.2), (0, 0, 0, 1))
    _, _, terminated, _, info = env.step(np.r_[obs["proprio"][:7], 1.0])
    assert terminated and not info["success"]
    assert info["failure"] and "target_cup" in info["failure"]


def test_malformed_action_is_rejected(env_factory):
    env = env_factory("close_box")
    env.reset(seed=0)
    for action in (np.zeros(5), np.full(8, np.nan), np.zeros((2, 4)), np.zeros((1, 8))):
        with pytest.raises(ValueError, match="action: 8 finite numbers"):
            env.step(action)


def test_bad_poses_and_states_are_refused_naming_the_argument(env_factory):
    env = env_factory("pick_up_cup")
    env.reset(seed=0)
    state = env.get_state()
    for xyz, quat, needle in [
        ((np.nan, 0, 0.1), (0, 0, 0, 1), "xyz: every entry must be finite"),
        ((0.5, 0, 0.1), (0, 0, 0, 0), "quat_xyzw: a rotation needs a nonzero quaternion"),
        ((0.5, 0, 0.1), (0, 0, np.inf, 1), "quat_xyzw: every entry must be finite"),
        ((0.5, 0), (0, 0, 0, 1), "xyz: expected shape (3,)"),
    ]:
        with pytest.raises(ValueError, match=needle.replace("(", r"\(").replace(")", r"\)")):
            env.set_object_pose("target_cup", xyz, quat)
    broken = state.copy()
    broken[env.state_slice("robot_q").start] = np.inf
    with pytest.raises(ValueError, match="state: every entry must be finite"):
        env.reset_to(broken)
    np.testing.assert_array_equal(env.get_state(), state)  # nothing was half-applied
    env.set_object_pose("target_cup", (0.5, 0.0, 0.06), (0, 0, 0, 2))  # scaled: normalised, accepted
    np.testing.assert_allclose(np.linalg.norm(env.get_object_pose("target_cup")[1]), 1.0, atol=1e-6)


def test_stepping_follows_gymnasium_s_rules(env_factory):
    fresh = pocr_bench.make_env("close_box", backend=env_factory("close_box").backend_name, image_size=32)
    try:
        with pytest.raises(gym.error.ResetNeeded, match="call reset"):
            fresh.step(np.zeros(8))
    finally:
        fresh.close()
    env = env_factory("close_box")
    obs, _ = env.reset(seed=0)
    hold = np.r_[obs["proprio"][:7], 1.0]
    for _ in range(env.task.max_keyframes):
        *_, terminated, truncated, _ = env.step(hold)
        if terminated or truncated:
            break
    assert truncated and env.keyframes_done == env.task.max_keyframes
    with pytest.raises(gym.error.ResetNeeded, match="episode has ended"):
        env.step(hold)
    env.reset_to(env.get_state())  # a restored state is an episode under way again
    env.reset(seed=0)
    env.step(hold)


def test_an_integer_like_image_size_is_accepted_and_a_closed_env_refuses_to_step():
    env = pocr_bench.make_env("close_box", image_size=np.int64(32))
    obs, _ = env.reset(seed=0)
    assert obs["rgb"].shape == (32, 32, 3)
    env.close()
    env.close()  # twice is harmless
    with pytest.raises(gym.error.ClosedEnvironmentError):
        env.step(np.r_[obs["proprio"][:7], 1.0])


# ---------------------------------------------------------------------------------------------
# Each success condition, set up directly with poses, so none can be trivially true.


def _success(env):
    return env._info()["success"]


def _place(env, name, xyz, yaw=0.0):
    env.set_object_pose(name, xyz, quat_from_rpy((0, 0, yaw)))


def _frame_point(env, name, local):
    pos, quat = env.get_object_pose(name)
    return compose(pos, quat, local, (0, 0, 0, 1))[0]


@pytest.mark.parametrize("task", ["pick_up_cup", "pick_up_cup_novel_distractors"])
def test_cup_lifted_by_hand_but_not_grasped_fails(env_factory, task):
    env = env_factory(task)
    env.reset(seed=0)
    pos, quat = env.get_object_pose("target_cup")
    env.set_object_pose("target_cup", pos + (0, 0, 0.1), quat)
    conditions = env.evaluate_success()
    assert conditions["lifted(object=target_cup, height=0.025)"]
    assert not conditions["grasped(object=target_cup)"]
    assert not _success(env)


PLACEMENTS = [
    # task, object, container, local points that must fail (beside it, above it, on its rim), one that succeeds
    ("put_rubbish_in_bin", "rubbish", "bin", [(0.0, 0.2, 0.0), (0.0, 0.0, 0.2)], (0.03, -0.02, 0.01)),
    ("stack_wine", "wine_bottle", "wine_rack", [(0.2, 0.0, 0.0), (0.0, 0.0, 0.079)], (0.0, 0.0, 0.018)),
    ("phone_on_base", "phone", "phone_base", [(0.0, 0.2, 0.0), (0.0, 0.0, 0.12)], (0.0, 0.0, 0.031)),
]


@pytest.mark.parametrize("task,name,container,failing,succeeding", PLACEMENTS, ids=[p[0] for p in PLACEMENTS])
def test_object_placed_beside_fails_inside_succeeds(env_factory, task, name, container, failing, succeeding):
    env = env_factory(task)
    env.reset(seed=0)
    assert not _success(env)
    for local in failing:
        _place(env, name, _frame_point(env, container, local))
        assert not _success(env), local
    _place(env, name, _frame_point(env, container, succeeding))
    assert _success(env)


def test_water_in_the_pot_succeeds_beside_fails(env_factory):
    env = env_factory("water_plants")
    env.reset(seed=0)
    assert not _success(env)
    env.drops_spawned = 5
    for i in range(5):
        env.backend.set_drop(i, _frame_point(env, "plant", (0.1 + 0.01 * i, 0.0, 0.01)), (0, 0, 0))
    assert not _success(env)
    for i in range(4):
        env.backend.set_drop(i, _frame_point(env, "plant", (0.01 * i, 0.0, 0.05)), (0, 0, 0))
    assert not _success(env)  # four drops are not enough
    env.backend.set_drop(4, _frame_point(env, "plant", (0.0, 0.01, 0.05)), (0, 0, 0))
    assert _success(env)


# RLBench's JointCondition: moved more than 2.6 rad from the box's 150° start (so within 1.03° of
# shut), more than 1.79 rad from the laptop's 105° (within 2.44°).
@pytest.mark.parametrize(
    "task,name,short_deg,shut_deg", [("close_box", "box", 2.0, 0.5), ("close_laptop_lid", "laptop", 3.0, 1.5)]
)
def test_lid_half_closed_fails_shut_succeeds(env_factory, task, name, short_deg, shut_deg):
    env = env_factory(task)
    env.reset(seed=0)
    assert not _success(env)
    env.backend.set_joint_state(name, [math.radians(45)], [0.0])
    assert not _success(env)
    env.backend.set_joint_state(name, [math.radians(short_deg)], [0.0])
    assert not _success(env)
    env.backend.set_joint_state(name, [math.radians(shut_deg)], [0.0])
    assert _success(env)


def _friction_of(env, name):
    if env.backend_name == "pybullet":
        return pb.getDynamicsInfo(env.backend.bodies[name], -1, physicsClientId=env.backend.client)[1]
    shapes = env.backend._body(name).get_collision_shapes()
    return shapes[0].get_physical_material().dynamic_friction


def test_task_file_friction_reaches_the_simulator(tmp_path, backend):
    text = (
        (tasks_dir() / "pick_up_cup.toml")
        .read_text()
        .replace('name = "distractor_cup"', 'name = "distractor_cup"\nfriction = 0.3')
    )
    path = tmp_path / "slippery.toml"
    path.write_text(text)
    env = pocr_bench.make_env(str(path), backend=backend, image_size=32)
    try:
        assert _friction_of(env, "distractor_cup") == pytest.approx(0.3) and _friction_of(
            env, "target_cup"
        ) == pytest.approx(1.0)
    finally:
        env.close()


def test_unknown_backend_is_a_usage_error():
    with pytest.raises(UsageError, match="unknown backend 'mujoco': choose one of pybullet, sapien"):
        pocr_bench.make_env("close_box", backend="mujoco")


def test_inverse_kinematics_reaches_the_pose_from_the_current_joints(env_factory):
    """Each backend's IK, from the posture the arm is in, for targets up to 1 cm away (the
    min-jerk motions ask for about 5 mm every 4 physics steps): the returned joints put the
    grasp point within 2 mm and 0.6° of the target."""
    env = env_factory("pick_up_cup")
    env.reset(seed=0)
    start_pos, start_quat = env.backend.ee_pose()
    rng = np.random.default_rng(0)
    q0, qd0 = env.backend.get_robot_state()
    for offset in rng.uniform(-0.01, 0.01, (6, 3)) / np.sqrt(3):
        env.backend.set_robot_state(q0, qd0)
        target = np.asarray(start_pos) + offset
        arm = env.backend.inverse_kinematics(target, start_quat)
        env.backend.set_robot_state(np.concatenate([arm, q0[7:]]), np.zeros_like(qd0))
        reached_pos, reached_quat = env.backend.ee_pose()
        assert np.linalg.norm(np.asarray(reached_pos) - target) < 2e-3, (offset, reached_pos)
        assert angle_between(reached_quat, start_quat) < np.radians(0.6), offset
