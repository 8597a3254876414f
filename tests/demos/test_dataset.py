import json
import resource
import shutil
import subprocess
import time

import h5py
import numpy as np
import pytest

from pocr_bench.demos import dataset
from pocr_bench.demos.dataset import collect
from pocr_bench.demos.reader import read_demos
from pocr_bench.errors import UsageError

from ..runs import cli_command

REPORT_KEYS = {
    "task",
    "backend",
    "attempts",
    "successes",
    "demos",
    "expert_success_rate",
    "seconds",
    "frames",
}


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos")
    report = collect("pick_up_cup", num_demos=2, seed=7, out_dir=out, image_size=48, progress=False)
    return out, report


def test_layout_and_attributes(collected):
    out, report = collected
    with h5py.File(out / "pick_up_cup.h5") as f:
        data = f["data"]
        assert data.attrs["task"] == "pick_up_cup" and data.attrs["backend"] == "pybullet"
        assert json.loads(data.attrs["objects"]) == {"1": "target_cup", "2": "distractor_cup", "3": "robot"}
        assert "pybullet" in json.loads(data.attrs["versions"])
        assert sorted(data) == ["demo_0", "demo_1"]
        demo = data["demo_0"]
        n = demo.attrs["num_samples"]
        assert demo["obs/rgb"].shape == (n, 48, 48, 3) and demo["obs/rgb"].dtype == np.uint8
        assert demo["obs/seg"].shape == (n, 48, 48) and demo["obs/seg"].dtype == np.int32
        assert demo["obs/proprio"].shape == (n, 8)
        assert demo["actions"].shape == (n, 8) and demo["states"].shape[0] == n
        frames = demo["frame_index"][()]
        keyframes = demo["keyframes"][()]
        # every 10th dense frame and every keyframe before the last are stored
        assert set(range(0, keyframes[-1], 10)) | set(keyframes[:-1]) == set(frames)
        # the action of a stored frame is the pose + gripper at the next keyframe
        ee, gripper = demo["dense/ee_pose"][()], demo["dense/gripper_open"][()]
        nxt = keyframes[np.searchsorted(keyframes, frames, side="right")]
        np.testing.assert_allclose(demo["actions"][()], np.hstack([ee[nxt], gripper[nxt, None]]), atol=1e-6)
        assert set(np.unique(demo["actions"][:, 7])) <= {0.0, 1.0}
        assert demo["dense/states"].shape[0] == len(ee) > keyframes[-1]
        assert "seed" in demo.attrs
    assert report.demos == 2 and report.successes == 2 and report.attempts >= 2


def test_same_arguments_same_arrays_and_bytes(collected, tmp_path):
    out, _ = collected
    time.sleep(1.1)  # HDF5 times its objects to the second: a later second, so times would show
    collect("pick_up_cup", num_demos=2, seed=7, out_dir=tmp_path, image_size=48, progress=False)
    # The same bytes, as the file's digest keys the encodings cached from it.
    assert (out / "pick_up_cup.h5").read_bytes() == (tmp_path / "pick_up_cup.h5").read_bytes()
    with h5py.File(out / "pick_up_cup.h5") as a, h5py.File(tmp_path / "pick_up_cup.h5") as b:

        def items(f):
            found = {}
            f.visititems(
                lambda name, obj: found.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None
            )
            return found

        first, second = items(a), items(b)
        assert first.keys() == second.keys()
        for key in first:
            np.testing.assert_array_equal(first[key], second[key], err_msg=key)


def test_an_interrupted_collection_leaves_no_file(tmp_path, monkeypatch):
    real = dataset.run_expert_episode
    calls = {"n": 0}

    def dying(env, seed):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(env, seed)

    monkeypatch.setattr(dataset, "run_expert_episode", dying)
    with pytest.raises(KeyboardInterrupt):
        collect("close_box", num_demos=3, seed=0, out_dir=tmp_path, image_size=32, progress=False)
    assert list(tmp_path.iterdir()) == []


def test_cli_collect_writes_report(tmp_path):
    report_path = tmp_path / "report.json"
    result = subprocess.run(
        cli_command(
            "collect",
            "--task",
            "close_box",
            "--num-demos",
            "1",
            "--seed",
            "3",
            "--out",
            str(tmp_path / "demos"),
            "--image-size",
            "32",
            "--report-json",
            str(report_path),
            "--no-progress",
        ),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert "expert success" in result.stdout
    report = json.loads(report_path.read_text())
    assert REPORT_KEYS <= set(report)
    assert report["demos"] == 1 and 0 < report["expert_success_rate"] <= 1
    assert (tmp_path / "demos" / "close_box.h5").is_file()


def _damaged(collected, tmp_path, damage):
    out, _ = collected
    path = tmp_path / "damaged.h5"
    shutil.copy(out / "pick_up_cup.h5", path)
    with h5py.File(path, "r+") as f:
        damage(f["data"])
    return path


def _replace(group, key, value):
    del group[key]
    group[key] = value


DAMAGES = [
    ("no task", lambda d: d.attrs.__delitem__("task"), "data.attrs['task']: missing"),
    ("no objects", lambda d: d.attrs.__delitem__("objects"), "data.attrs['objects']: missing"),
    (
        "objects not JSON",
        lambda d: d.attrs.__setitem__("objects", "{1: cup"),
        "data.attrs['objects']: not JSON",
    ),
    ("no robot", lambda d: d.attrs.__setitem__("objects", '{"1": "target_cup"}'), "names no robot"),
    ("stray group", lambda d: d.create_group("demoX"), "data/demoX: unexpected group"),
    (
        "zero frames",
        lambda d: [
            _replace(d["demo_0"], k, d["demo_0"][k][()][:0])
            for k in ("obs/rgb", "obs/seg", "obs/proprio", "actions", "is_keyframe", "frame_index")
        ],
        "holds no frames",
    ),
    (
        "float64 rgb",
        lambda d: _replace(d["demo_0"], "obs/rgb", d["demo_0"]["obs/rgb"][()].astype(np.float64)),
        "obs/rgb: dtype float64",
    ),
    (
        "half-size rgb",
        lambda d: _replace(
            d["demo_0"], "obs/seg", np.repeat(np.repeat(d["demo_0"]["obs/seg"][()], 2, 1), 2, 2)
        ),
        "obs/seg: shape",
    ),
    (
        "float seg",
        lambda d: _replace(d["demo_0"], "obs/seg", d["demo_0"]["obs/seg"][()].astype(np.float32)),
        "obs/seg: dtype float32",
    ),
    ("missing actions", lambda d: d["demo_1"].__delitem__("actions"), "data/demo_1/actions: missing"),
    # Files from elsewhere: a task name that is a path, arrays kept outside the file, a header
    # declaring more than memory holds.
    ("task as a path", lambda d: d.attrs.__setitem__("task", "../../E/x"), "'../../E/x' is not a task name"),
    ("task not text", lambda d: d.attrs.__setitem__("task", 3), "data.attrs['task']: '3' is not a task name"),
    (
        "external bytes",
        lambda d: _replace_with(d["demo_0"], "obs/proprio", external=[("/etc/passwd", 0, 8 * 8 * 4)]),
        "data/demo_0/obs/proprio: its bytes are stored outside the file",
    ),
    (
        "external link",
        lambda d: _replace(d["demo_0"], "actions", h5py.ExternalLink("/tmp/elsewhere.h5", "/actions")),
        "data/demo_0/actions: a link",
    ),
    (
        "linked group",
        lambda d: _replace(d["demo_0"], "obs", h5py.SoftLink("/data/demo_1/obs")),
        "data/demo_0/obs: a link",
    ),
    (
        "10^9 frames",
        lambda d: _replace_with(d["demo_0"], "obs/rgb", shape=(10**9, 128, 128, 3), chunks=(1, 128, 128, 3)),
        "declares 49,152,000,000,000 bytes over 0 stored",
    ),
]


def _replace_with(group, key, **dataset):
    """``group[key]`` replaced by an empty dataset of its dtype and shape (or ``dataset``'s)."""
    old = group[key]
    settings = {"shape": old.shape, "dtype": old.dtype} | dataset
    del group[key]
    group.create_dataset(key, **settings)


@pytest.mark.parametrize("case,damage,needle", DAMAGES, ids=[d[0] for d in DAMAGES])
def test_a_damaged_demo_file_is_named_and_refused(collected, tmp_path, case, damage, needle):
    path = _damaged(collected, tmp_path, damage)
    with pytest.raises(UsageError) as error:
        read_demos(path)
    assert str(path) in str(error.value) and needle in str(error.value)


def test_segcheck_on_a_damaged_file_is_one_line(collected, tmp_path):
    path = _damaged(collected, tmp_path, DAMAGES[6][1])
    result = subprocess.run(
        cli_command("segcheck", "--data", str(path), "--where", "gt"),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2 and result.stderr.count("\n") == 1 and "dtype float64" in result.stderr


def test_a_full_disk_stops_collection_at_the_first_failed_write(tmp_path):
    """A file-size limit fails HDF5's writes as a full disk does (EFBIG for ENOSPC): the first
    failure ends the collection with one line, and nothing is left; before, HDF5 met it in its
    destructors, printed a traceback per object, wrote on and could segfault."""

    def limit_file_size():  # Python ignores SIGXFSZ, so a write past the limit fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))

    out = tmp_path / "demos"
    result = subprocess.run(
        cli_command("collect", "--task", "close_box", "--num-demos", "40")
        + ["--out", str(out), "--image-size", "64", "--no-progress"],
        capture_output=True,
        text=True,
        timeout=300,
        preexec_fn=limit_file_size,
    )
    assert result.returncode == 2, result.stderr[-2000:]
    (line,) = [line for line in result.stderr.splitlines() if not line.startswith("pybullet build time")]
    assert f"{out / 'close_box.h5'}: File too large (EFBIG)" in line
    assert list(out.iterdir()) == []


def test_a_terminated_collection_cleans_up(tmp_path):
    process = subprocess.Popen(
        cli_command(
            "collect", "--task", "close_box", "--num-demos", "50", "--out", str(tmp_path), "--no-progress"
        ),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 120
    while time.time() < deadline and not list(tmp_path.glob(".close_box.h5.tmp-*")):
        time.sleep(0.05)
    process.terminate()
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 143 and "terminated" in stderr
    assert list(tmp_path.iterdir()) == []
