"""The sweep's start order: seed by seed, longest first, no two runs of one encoding at once."""

from pocr_bench.bench.methods import get_method
from pocr_bench.bench.presets import PRESETS, Job, jobs_of
from pocr_bench.bench.schedule import Dispatcher, encoding_key, run_order


def _key(job):
    return encoding_key(get_method(job.method), job.task)


def test_location_variants_seeds_and_demo_counts_share_one_encoding():
    base = _key(Job("pick_up_cup", "pocr/felzenszwalb-effnet", 0, 100))
    assert base == _key(Job("pick_up_cup", "pocr/felzenszwalb-effnet/centroid", 2, 25))
    assert base == _key(Job("pick_up_cup", "pocr/felzenszwalb-effnet/no-loc", 1, 100))
    assert base != _key(Job("pick_up_cup", "pocr/felzenszwalb-effnet/no-screen", 0, 100))
    assert base != _key(Job("close_box", "pocr/felzenszwalb-effnet", 0, 100))
    assert _key(Job("pick_up_cup", "state", 0, 100)) is None
    assert _key(Job("pick_up_cup", "scratch", 0, 100)) is None


def test_runs_start_seed_by_seed_and_longest_first():
    preset = PRESETS["study"]
    jobs = jobs_of(preset)
    ordered = run_order(jobs, lambda job: job, get_method, list(preset.seeds))
    assert sorted(map(id, ordered)) == sorted(map(id, jobs))  # a permutation
    seeds = [job.seed for job in ordered]
    assert seeds == sorted(seeds)
    first_seed = [job for job in ordered if job.seed == 0 and job.task == "pick_up_cup"]
    # The encoding with the most masks comes first; the ceiling, which encodes nothing and
    # trains the smallest model, comes last.
    assert first_seed[0].method == "pocr/felzenszwalb-effnet/no-screen"
    assert first_seed[-1].method == "state"
    # Later seeds read the encodings back: their order is by training cost alone, a policy that
    # trains a CNN on pixels at every step first.
    second_seed = [job.method for job in ordered if job.seed == 1 and job.task == "pick_up_cup"]
    assert get_method(second_seed[0]).trains_on_pixels and second_seed[-1] == "state"


def test_a_run_waits_while_another_run_makes_its_encoding():
    jobs = [
        Job("pick_up_cup", "pocr/felzenszwalb-effnet", 0, 100),
        Job("pick_up_cup", "pocr/felzenszwalb-effnet/centroid", 0, 100),
        Job("pick_up_cup", "state", 0, 100),
        Job("pick_up_cup", "pocr/felzenszwalb-effnet/no-loc", 0, 100),
    ]
    dispatcher = Dispatcher(jobs, _key)
    leader = dispatcher.next()
    assert leader.method == "pocr/felzenszwalb-effnet"
    # The centroid variant would only wait for the leader's encoding: the ceiling goes instead.
    assert dispatcher.next().method == "state"
    # Everything left waits on the running encoding: the first in order is handed out anyway.
    assert dispatcher.next().method == "pocr/felzenszwalb-effnet/centroid"
    dispatcher.finished(leader)
    assert dispatcher.next().method == "pocr/felzenszwalb-effnet/no-loc"
    assert not dispatcher
