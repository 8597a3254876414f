"""The arm's reach (sim/reach.py) and the whole-task placement it screens (sim/env.py)."""

import math

import numpy as np
import pybullet as pb
import pybullet_data
import pytest
from scipy.spatial.transform import Rotation

from pocr_bench.assets import build_asset
from pocr_bench.learn.inputs import randomised_headings
from pocr_bench.sim import reach
from pocr_bench.sim.env import PLACEMENT_TRIES, sample_episode
from pocr_bench.sim.geometry import quat_to_matrix
from pocr_bench.task.spec import TaskFileError, load_task


def _models(task):
    return {o.name: build_asset(o.asset, o.color, o.params) for o in task.objects}


def test_the_kinematic_chain_is_pybullets_panda():
    client = pb.connect(pb.DIRECT)
    try:
        robot = pb.loadURDF(
            f"{pybullet_data.getDataPath()}/franka_panda/panda.urdf",
            [0, 0, 0],
            useFixedBase=True,
            physicsClientId=client,
        )
        rng = np.random.default_rng(0)
        for q in [reach.HOME_ARM, *rng.uniform(reach.LOWER, reach.UPPER, size=(50, 7))]:
            for joint, value in enumerate(q):
                pb.resetJointState(robot, joint, value, physicsClientId=client)
            state = pb.getLinkState(robot, 11, computeForwardKinematics=True, physicsClientId=client)
            ours = reach.grasp_pose(q)
            np.testing.assert_allclose(ours[:3, 3], state[4], atol=1e-5)
            np.testing.assert_allclose(ours[:3, :3], quat_to_matrix(np.array(state[5])), atol=1e-5)
    finally:
        pb.disconnect(client)


def test_a_pose_the_arm_takes_is_solved_and_one_beyond_it_is_not():
    rng = np.random.default_rng(1)
    top_down = (1.0, 0.0, 0.0, 0.0)  # the hand pointing down, as the experts hold it
    for target in rng.uniform((0.35, -0.3, 0.05), (0.65, 0.3, 0.35), size=(10, 3)):
        q = reach.solve(target, top_down)
        assert q is not None and np.all(q >= reach.LOWER) and np.all(q <= reach.UPPER)
        assert np.linalg.norm(reach.grasp_pose(q)[:3, 3] - target) < reach.POSITION_TOLERANCE_M
    assert reach.solve((1.3, 0.0, 0.1), top_down) is None  # 1.3 m out: beyond the arm
    assert not reach.reachable([((0.5, 0.0, 0.2), top_down), ((1.3, 0.0, 0.1), top_down)])


def test_the_whole_task_is_placed_as_one_group_at_any_yaw():
    """put_rubbish_in_bin's layout is fixed: every episode moves and turns it as one body."""
    task = load_task("put_rubbish_in_bin")
    models = _models(task)
    layout = {o.name: np.array([o.spawn.x[0], o.spawn.y[0]]) for o in task.objects}
    bin_to_others = sorted(np.linalg.norm(layout["bin"] - layout[n]) for n in layout if n != "bin")
    headings = []
    for seed in range(30):
        placed = sample_episode(task, models, np.random.default_rng(seed)).placement
        spots = {name: np.array(p[:2]) for name, p in placed.items()}
        # The rubbish may trade places with a tomato, so the distances from the bin are the layout's.
        assert sorted(np.linalg.norm(spots["bin"] - spots[n]) for n in spots if n != "bin") == pytest.approx(
            bin_to_others, abs=1e-9
        )
        headings.append(placed["bin"][2])
    assert np.ptp(np.degrees(headings)) > 300  # RLBench's ±3.14 rad, not a narrow cone
    assert all(randomised_headings(task))  # so the state ceiling sees every object's heading


def test_a_placement_out_of_reach_is_drawn_again_and_only_reachable_ones_are_kept():
    task = load_task("close_laptop_lid")  # any yaw: behind a far screen is sometimes out of reach
    models = _models(task)
    redraws = [sample_episode(task, models, np.random.default_rng(seed)).redraws for seed in range(60)]
    assert sum(redraws) > 0
    # The same seed draws the same placements: the screening belongs to no simulator.
    again = [sample_episode(task, models, np.random.default_rng(seed)).redraws for seed in range(60)]
    assert again == redraws


def test_a_task_no_placement_of_which_is_reachable_names_its_file(tmp_path):
    text = load_task("close_box").path.read_text().replace("x = [0.42, 0.52]", "x = [1.9, 1.95]")
    path = tmp_path / "far_box.toml"
    path.write_text(text)
    task = load_task(str(path))
    with pytest.raises(
        TaskFileError, match=rf"{PLACEMENT_TRIES} placements in a row .* out of the arm's reach"
    ):
        sample_episode(task, _models(task), np.random.default_rng(0))


def test_rlbench_joint_condition_is_measured_from_the_task_files_start():
    task = load_task("close_box")
    (condition,) = task.success
    assert condition.kind == "joint_moved" and condition.args["more_than_rad"] == 2.6
    assert task.object("box").joints["lid"] == (2.617994, 2.617994)
    assert math.degrees(2.617994 - 2.6) == pytest.approx(1.03, abs=0.01)  # within about 1° of shut


def test_the_rotation_error_is_the_turn_between_the_orientations_even_a_half_turn():
    rng = np.random.default_rng(2)
    for vector in [*rng.normal(size=(5, 3)), np.pi * np.array([0.6, -0.8, 0.0]), [0.0, 0.0, np.pi]]:
        target = Rotation.from_rotvec(vector).as_matrix()
        error = reach._rotation_error(target, np.eye(3))
        np.testing.assert_allclose(Rotation.from_rotvec(error).as_matrix(), target, atol=1e-9)
