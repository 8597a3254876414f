"""The rollout loop: episodes stepped side by side roll out as they do one after another."""

import dataclasses

import numpy as np
import pytest
import torch
from rerun.chunk import RrdReader

from pocr_bench import make_env
from pocr_bench.bench.methods import get_method
from pocr_bench.bench.presets import Job, resolve_preset
from pocr_bench.bench.run import ensure_demos, keyframe_budget, training_inputs, with_keyframe_budget
from pocr_bench.config import TrainConfig
from pocr_bench.demos.reader import read_demos
from pocr_bench.learn.evaluate import evaluate, evaluation_seeds
from pocr_bench.sim.env import VISIBILITY_IMAGE_SIZE
from pocr_bench.sim.pybullet_backend import PyBulletBackend
from pocr_bench.viz.recorders import rollout_recorders

TASK = "pick_up_cup"


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """The smoke preset's demos of the task, in a run folder of their own."""
    preset = resolve_preset("smoke", tasks=[TASK], seeds=[0])
    out = tmp_path_factory.mktemp("rollouts")
    ensure_demos(TASK, preset, out)
    return preset, out


def _trained(smoke, method):
    """A policy of ``method`` after a few gradient steps, its observer, and the rollouts' task."""
    preset, out = smoke
    job = Job(TASK, method.name, 0, preset.config.data.demos)
    inputs = training_inputs(preset, job, method, out, None)
    frames, observer, demos = inputs.frames, inputs.observer, inputs.demos
    torch.manual_seed(0)
    policy, _ = frames.train(method, dataclasses.replace(preset.config, train=TrainConfig(steps=40)), 0)
    return policy.eval(), observer, with_keyframe_budget(TASK, keyframe_budget(demos))


def _rollouts(task, lanes: int, policy, observer, seeds, record_dir):
    """``evaluate`` with ``lanes`` envs, and every action each seed's episode took."""
    actions = {}
    envs = []
    for _ in range(lanes):
        env = make_env(task)
        reset, step = env.reset, env.step

        def logged_reset(*args, _env=env, _reset=reset, **kwargs):
            _env.current_seed = kwargs["seed"]
            actions[kwargs["seed"]] = []
            return _reset(*args, **kwargs)

        def logged_step(action, _env=env, _step=step):
            actions[_env.current_seed].append(np.array(action))
            return _step(action)

        env.reset, env.step = logged_reset, logged_step
        envs.append(env)
    try:
        recorders = rollout_recorders(record_dir, 2) if record_dir is not None else None
        return evaluate(envs, policy, observer, seeds, recorders), actions
    finally:
        for env in envs:
            env.close()


@pytest.mark.parametrize(
    "method",
    [
        # Slots without a frozen encoder, so no sum depends on the batch; a recurrent policy,
        # whose memory each episode must keep to itself.
        dataclasses.replace(get_method("pocr/gt-none"), name="pocr/gt-none/rnn", policy="rnn"),
        get_method("state"),  # the poses are read from each episode's own env
    ],
    ids=lambda m: m.name,
)
def test_episodes_side_by_side_roll_out_as_one_after_another(smoke, tmp_path, method):
    policy, observer, task = _trained(smoke, method)
    seeds = evaluation_seeds(3)  # with two envs the third seed goes to the one that frees first
    alone, alone_actions = _rollouts(task, 1, policy, observer, seeds, tmp_path / "alone")
    paired, paired_actions = _rollouts(task, 2, policy, observer, seeds, tmp_path / "paired")
    assert set(paired_actions) == set(seeds)
    for seed in seeds:
        assert len(paired_actions[seed]) == len(alone_actions[seed]) > 0
        assert all(np.array_equal(a, b) for a, b in zip(paired_actions[seed], alone_actions[seed])), seed
    assert paired.successes == alone.successes and paired.first_keyframe_errors == alone.first_keyframe_errors
    assert [dataclasses.astuple(a) for a in paired.attributions] == [
        dataclasses.astuple(a) for a in alone.attributions
    ]
    names = [f"{TASK}-seed{seed}.rrd" for seed in seeds[:2]]  # recorded side by side, in seed order
    assert (
        [p.split("/")[-1] for p in paired.recordings] == names == [p.split("/")[-1] for p in alone.recordings]
    )

    for path in paired.recordings:
        entities = {str(c.entity_path).lstrip("/") for c in RrdReader(path).stream().to_chunks()}
        assert {"camera/rgb", "policy/action"} <= entities


def test_a_policy_that_reads_no_frame_rolls_out_the_same_without_rendering_one(smoke, tmp_path, monkeypatch):
    """``state`` reads the simulator: its rollouts render only the placements' visibility checks,
    unless they are recorded, and take the same actions either way."""
    policy, observer, task = _trained(smoke, get_method("state"))
    seeds = evaluation_seeds(2)
    sizes = []
    render = PyBulletBackend.render
    monkeypatch.setattr(
        PyBulletBackend, "render", lambda self, *size: sizes.append(size) or render(self, *size)
    )
    unseen, unseen_actions = _rollouts(task, 1, policy, observer, seeds, None)
    unseen_sizes, sizes[:] = list(sizes), []
    recorded, recorded_actions = _rollouts(task, 1, policy, observer, seeds, tmp_path)
    assert unseen_sizes and set(unseen_sizes) == {(VISIBILITY_IMAGE_SIZE,)}
    steps = sum(len(actions) for actions in recorded_actions.values())
    assert sizes.count(()) >= steps > 0  # recorded: a frame after every keyframe
    assert unseen.successes == recorded.successes
    for seed in seeds:
        assert len(unseen_actions[seed]) == len(recorded_actions[seed])
        assert all(np.array_equal(a, b) for a, b in zip(unseen_actions[seed], recorded_actions[seed]))


def test_a_failing_rollout_leaves_no_recording_of_any_episode_under_way(smoke, tmp_path):
    policy, observer, task = _trained(smoke, get_method("state"))
    envs = [make_env(task) for _ in range(2)]

    def failing_step(action):  # the second env's first step, both episodes under way
        raise RuntimeError("simulator lost")

    envs[1].step = failing_step
    try:
        with pytest.raises(RuntimeError, match="simulator lost"):
            evaluate(envs, policy, observer, evaluation_seeds(2), rollout_recorders(tmp_path, 2))
    finally:
        for env in envs:
            env.close()
    assert list(tmp_path.iterdir()) == []


def test_side_by_side_frames_get_the_slots_each_gets_alone(smoke):
    """The frames of several episodes go through the where pipeline and the encoder together:
    the same bindings, and embeddings equal to within the encoder's rounding at another batch size."""
    preset, out = smoke
    method = get_method("pocr/gt-effnet")
    _, observer, _ = _trained(smoke, method)
    representation = observer.representation
    _, demos = read_demos(out / "demos" / f"{TASK}.h5")
    rgb = np.stack([demo.rgb[1] for demo in demos])  # the second frame of each demo, after its first
    seg = np.stack([demo.seg[1] for demo in demos])
    firsts = [representation.pipeline.frame(d.rgb[0], d.seg[0], None).binding for d in demos]
    together, frames = representation.observe(rgb, seg, firsts)
    for i in range(len(demos)):
        alone, [frame] = representation.observe(rgb[i : i + 1], seg[i : i + 1], firsts[i : i + 1])
        assert np.array_equal(frame.binding.masks, frames[i].binding.masks)
        for key in ("valid", "locations"):
            assert np.array_equal(alone[key][0], together[key][i]), key
        valid = together["valid"][i]
        a, b = alone["embeddings"][0][valid], together["embeddings"][i][valid]
        cosine = (a * b).sum(-1) / np.linalg.norm(a, axis=-1) / np.linalg.norm(b, axis=-1)
        assert valid.any() and cosine.min() > 0.9999
