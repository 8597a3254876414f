"""Demo collection into HDF5 files in robomimic's layout.

``data`` carries the task, backend, image size, package versions and the id → object name map;
each ``data/demo_<i>`` holds, for every stored frame (every keyframe and every 10th dense frame
before the last keyframe): ``obs/rgb``, ``obs/seg``, ``obs/proprio``, ``actions`` (the next
keyframe: end-effector pose + gripper open), ``states`` (for ``env.reset_to``), and the dense
low-dimensional trajectory under ``dense/``.
"""

from __future__ import annotations

import errno
import json
import os
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import h5py
import numpy as np
from tqdm import tqdm

from ..errors import UsageError
from ..io import atomic_path, package_versions, remove_stale_staging
from ..seeds import EVAL_COLLECTION_SEED, SEED_STRIDE, check_collection_seed
from ..sim.env import KeyframeEnv
from ..task.spec import task_digest
from .expert import expert_actions
from .keyframes import KEYFRAME_RULE, discover_keyframes, next_keyframe_targets

AUGMENT_EVERY = 10  # dense frames between extra stored frames (demo augmentation)


@dataclass
class Episode:
    seed: int
    success: bool
    dense_states: np.ndarray
    ee_poses: np.ndarray
    commanded_keyframes: list[int]
    gripper_changes: list[int]
    info: dict
    first_observation: dict  # the observation at dense frame 0, rendered by the reset


@dataclass
class CollectReport:
    task: str
    backend: str
    attempts: int
    successes: int
    demos: int
    expert_success_rate: float
    seconds: float
    frames: int
    dense_frames: int
    mean_keyframes: float
    demos_per_minute: float
    failures: list[dict]
    path: str


def episode_seed(seed: int, attempt: int) -> int:
    """The reset seed of a collection's attempt: disjoint from every evaluation's (see
    :mod:`pocr_bench.seeds`)."""
    if seed == EVAL_COLLECTION_SEED or not 0 <= attempt < SEED_STRIDE:
        raise ValueError(f"collection seed {seed}, attempt {attempt}: in the evaluation's seeds")
    return seed * SEED_STRIDE + attempt


def run_expert_episode(env, seed: int) -> Episode:
    """Reset with the seed, execute the expert's keyframes while recording the dense trajectory."""
    first_observation, _ = env.reset(seed=seed)
    env.start_recording()
    info: dict = {"success": False, "failure": None}
    for action in expert_actions(env):
        info = env.execute(action)
        if info["success"] or info["failure"]:
            break
    recording = env.stop_recording()
    return Episode(
        seed,
        bool(info["success"]),
        np.array(recording.states),
        np.array(recording.ee_poses),
        recording.commanded_keyframes,
        recording.gripper_changes,
        info,
        first_observation,
    )


def episode_arrays(env, episode: Episode) -> dict[str, np.ndarray]:
    """Everything stored for one successful episode; observations are rendered from the states."""
    dense = episode.dense_states
    gripper = dense[:, env.state_slice("scalars")][:, 1]
    qd = dense[:, env.state_slice("robot_qd")]
    keyframes = discover_keyframes(qd[:, :7], gripper, episode.ee_poses)
    stored = sorted(set(range(0, keyframes[-1], AUGMENT_EVERY)) | set(keyframes[:-1]))
    targets = next_keyframe_targets(np.array(stored), keyframes)
    actions = np.hstack([episode.ee_poses[targets], gripper[targets, None]]).astype(np.float32)
    rgb, seg, proprio = [], [], []
    for frame in stored:
        obs = episode.first_observation if frame == 0 else env.reset_to(dense[frame])
        rgb.append(obs["rgb"])
        seg.append(obs["seg"])
        proprio.append(obs["proprio"])
    object_poses = np.stack(
        [dense[:, env.state_slice(f"{name}/pose")] for name in env.task.object_names], axis=1
    )
    return {
        "obs/rgb": np.array(rgb, dtype=np.uint8),
        "obs/seg": np.array(seg, dtype=np.int32),
        "obs/proprio": np.array(proprio, dtype=np.float32),
        "actions": actions,
        "states": dense[stored],
        "frame_index": np.array(stored, dtype=np.int64),
        "is_keyframe": np.isin(stored, keyframes),
        "keyframes": np.array(keyframes, dtype=np.int64),
        "commanded_keyframes": np.array(episode.commanded_keyframes, dtype=np.int64),
        "dense/states": dense,
        "dense/joint_positions": dense[:, env.state_slice("robot_q")],
        "dense/joint_velocities": qd,
        "dense/ee_pose": episode.ee_poses,
        "dense/gripper_open": gripper.astype(np.float32),
        "dense/sim_time": dense[:, env.state_slice("scalars")][:, 0] / env.backend.sim_hz,
        "dense/object_poses": object_poses,
    }


def _store_demo(data, name: str, arrays: dict[str, np.ndarray], seed: int, attempt: int) -> None:
    """One demo's arrays as the group ``data/<name>``."""
    group = data.create_group(name)
    for key, value in arrays.items():
        # Level 1 compresses images 9x at a third of level 4's cost.
        compressed = {"compression": "gzip", "compression_opts": 1} if key.startswith("obs/") else {}
        group.create_dataset(key, data=value, track_times=False, **compressed)
    group.attrs.update({"seed": seed, "attempt": attempt, "num_samples": len(arrays["actions"])})


def _file_attributes(env, backend: str, image_size: int, seed: int, attempts: int, frames: int) -> dict:
    """The file's ``data`` attributes: what was collected, how, and by which versions."""
    return {
        "total": frames,
        "task": env.task.name,
        "task_digest": task_digest(env.task),
        "backend": backend,
        "image_size": image_size,
        "seed": seed,
        "attempts": attempts,
        "record_hz": 20,
        "keyframe_rule": KEYFRAME_RULE,
        "versions": json.dumps(package_versions()),
        "objects": json.dumps({str(k): v for k, v in env.objects.items()}),
        "state_layout": json.dumps(env.state_layout),
        "env_args": json.dumps(
            {
                "env_name": env.task.name,
                "type": "pocr_bench",
                "env_kwargs": {"backend": backend, "image_size": image_size},
            }
        ),
    }


@contextmanager
def _staged_hdf5(path: Path):
    """An HDF5 file written beside ``path`` and renamed onto it when the block ends without an
    error. A failed write (a full disk) stops the block where it happens, as one ``OSError`` naming
    ``path``: the file has no raw-data caches and is flushed after every demo, because HDF5 meets
    a failure met in a cache only in destructors, which print it and carry on writing (and can
    crash the interpreter later)."""
    access = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    access.set_fclose_degree(h5py.h5f.CLOSE_STRONG)  # closing the file closes what is open in it
    nelements, slots, _, preemption = access.get_cache()
    access.set_cache(nelements, slots, 0, preemption)  # no chunk cache
    access.set_sieve_buf_size(0)  # nor a buffer for small unchunked datasets
    # No creation times in the groups' headers: the same collection gives the same bytes, and a
    # file's digest keys the encodings cached from it.
    creation = h5py.h5p.create(h5py.h5p.FILE_CREATE)
    creation.set_obj_track_times(False)
    with atomic_path(path) as staging:
        f = h5py.File(h5py.h5f.create(os.fsencode(staging), h5py.h5f.ACC_TRUNC, fcpl=creation, fapl=access))
        try:
            yield f
        except OSError as failure:
            _close_failed(f, failure)
            if failure.filename is not None:  # another file's (a recording's): it names itself
                raise
            raise OSError(failure.errno, os.strerror(failure.errno or errno.EIO), str(path)) from failure
        try:
            f.close()
        except (OSError, RuntimeError) as failure:  # HDF5 reports a failed last flush as either
            raise OSError(errno.EIO, "HDF5 could not finish writing the file", str(path)) from failure


def _close_failed(f, failure: OSError) -> None:
    """Close a file whose write failed; its staging copy is removed next, so the close's own
    complaint (the same failure again, as HDF5 unwinds) only goes with the first one."""
    try:
        f.close()
    except (OSError, RuntimeError) as closing:
        failure.add_note(f"closing the file failed too: {closing}")


def collect(
    task: str,
    num_demos: int,
    seed: int,
    out_dir: str | os.PathLike,
    image_size: int = 128,
    backend: str = "pybullet",
    max_attempts: int | None = None,
    progress: bool = True,
    recorder=None,
) -> CollectReport:
    """Collect ``num_demos`` successful expert demos; ``recorder(env, demo_name, arrays)``, when
    given, sees every stored demo's arrays (see :func:`episode_arrays`)."""
    if num_demos < 1:
        raise UsageError(f"--num-demos must be at least 1, got {num_demos}")
    check_collection_seed(seed)
    if (max_attempts or 3 * num_demos) >= SEED_STRIDE:
        raise UsageError(
            f"--num-demos {num_demos}: its up to {max_attempts or 3 * num_demos:,} attempts would run into "
            f"the next collection seed's ({SEED_STRIDE:,} a seed); collect at most {SEED_STRIDE // 3 - 1:,}"
        )
    env = KeyframeEnv(task, backend=backend, image_size=image_size)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{env.task.name}.h5"
    remove_stale_staging(out_dir, path.name)
    tally = _Tally(num_demos, max_attempts or max(10, 3 * num_demos))
    start = time.perf_counter()
    bar = tqdm(
        total=num_demos, desc=f"collect {env.task.name}", unit="demo", disable=not progress, leave=False
    )
    try:
        with _staged_hdf5(path) as f:
            data = f.create_group("data")
            while tally.successes < num_demos:
                tally.check(env)
                episode = run_expert_episode(env, episode_seed(seed, tally.attempts))
                tally.attempts += 1
                if not episode.success:
                    tally.failed(episode)
                    bar.set_postfix(attempts=tally.attempts, failed=len(tally.failures))
                    continue
                name = f"demo_{tally.successes}"
                arrays = episode_arrays(env, episode)
                if recorder is not None:
                    recorder(env, name, arrays)
                _store_demo(data, name, arrays, episode.seed, tally.attempts - 1)
                f.flush()
                tally.stored(arrays, episode)
                bar.update(1)
            data.attrs.update(_file_attributes(env, backend, image_size, seed, tally.attempts, tally.frames))
    finally:
        bar.close()
        env.close()
    return tally.report(env.task.name, backend, time.perf_counter() - start, path)


@dataclass
class _Tally:
    """A collection's count of attempts, stored demos and failures, as it goes."""

    wanted: int
    max_attempts: int
    attempts: int = 0
    successes: int = 0
    frames: int = 0
    dense_frames: int = 0
    keyframe_counts: list = field(default_factory=list)
    failures: list = field(default_factory=list)

    def check(self, env) -> None:
        if self.attempts >= self.max_attempts:
            raise UsageError(
                f"{env.task.path or env.task.name}: the expert succeeded {self.successes} times in "
                f"{self.attempts} attempts, and {self.wanted} demos were asked for: check the task's "
                "success conditions and expert waypoints (`pocr-bench tasks` lists what it read)"
            )

    def failed(self, episode) -> None:
        info = episode.info
        self.failures.append(
            {"seed": episode.seed, "failure": info.get("failure"), "conditions": info.get("conditions")}
        )

    def stored(self, arrays: dict, episode) -> None:
        self.successes += 1
        self.frames += len(arrays["actions"])
        self.dense_frames += len(episode.dense_states)
        self.keyframe_counts.append(len(arrays["keyframes"]))

    def report(self, task: str, backend: str, seconds: float, path: Path) -> CollectReport:
        return CollectReport(
            task,
            backend,
            self.attempts,
            self.successes,
            self.successes,
            self.successes / self.attempts,
            round(seconds, 3),
            self.frames,
            self.dense_frames,
            float(np.mean(self.keyframe_counts)),
            round(60 * self.successes / seconds, 2),
            self.failures,
            str(path),
        )


def report_dict(report: CollectReport) -> dict:
    return asdict(report)
