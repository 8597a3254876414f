"""Cross-simulator parity: the expert on PyBullet and on SAPIEN with the same seeds.

Physics is compared episode by episode (success, keyframes found in the dense trajectory, how
far apart the objects end up). Rendering is compared with physics taken out: PyBullet's states
along its episode are loaded into the SAPIEN scene, both render from the same camera pose, and
each object's ground-truth mask is compared by IoU.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ..demos.dataset import run_expert_episode
from ..demos.keyframes import discover_keyframes
from ..io import package_versions, write_json_atomic, write_text_atomic
from ..sim.env import KeyframeEnv
from ..sim.geometry import angle_between

MASK_FRAMES_PER_EPISODE = 4  # the reset frame and up to three commanded keyframes


def _keyframe_count(env: KeyframeEnv, episode) -> int:
    dense = episode.dense_states
    return len(
        discover_keyframes(
            dense[:, env.state_slice("robot_qd")][:, :7],
            dense[:, env.state_slice("scalars")][:, 1],
            episode.ee_poses,
        )
    )


def _pose_difference(env: KeyframeEnv, state_a: np.ndarray, state_b: np.ndarray) -> tuple[float, float]:
    """Mean over objects of the position distance (m) and the rotation angle (deg)."""
    distances, angles = [], []
    for name in env.task.object_names:
        a, b = state_a[env.state_slice(f"{name}/pose")], state_b[env.state_slice(f"{name}/pose")]
        distances.append(float(np.linalg.norm(a[:3] - b[:3])))
        angles.append(float(np.degrees(angle_between(a[3:], b[3:]))))
    return float(np.mean(distances)), float(np.mean(angles))


def _mask_frames(episode) -> list[int]:
    frames = [0] + list(episode.commanded_keyframes)
    return frames[:MASK_FRAMES_PER_EPISODE]


def task_parity(task: str, episodes: int, image_size: int = 128, progress=None) -> dict:
    """Both backends, seeds 0..episodes-1; returns the per-task report."""
    bullet = KeyframeEnv(task, backend="pybullet", image_size=image_size)
    sapien = KeyframeEnv(task, backend="sapien", image_size=image_size)
    masks = _MaskOverlap(dict(bullet.objects))
    per_episode = []
    seconds = {"pybullet": 0.0, "sapien": 0.0}
    try:
        for seed in range(episodes):
            per_episode.append(_episode_parity(bullet, sapien, seed, seconds, masks))
            if progress:
                progress(seed + 1)
    finally:
        bullet.close()
        sapien.close()
    return _report(bullet.task.name, episodes, image_size, per_episode, seconds, masks)


class _MaskOverlap:
    """Per object, the pixels both backends' ground-truth masks share and cover, summed over frames."""

    def __init__(self, names: dict[int, str]):
        self.names = names
        self.intersections = {name: 0 for name in names.values()}
        self.unions = {name: 0 for name in names.values()}
        self.frames = 0

    def add(self, seg_a: np.ndarray, seg_b: np.ndarray) -> None:
        self.frames += 1
        for object_id, name in self.names.items():
            a, b = seg_a == object_id, seg_b == object_id
            self.intersections[name] += int((a & b).sum())
            self.unions[name] += int((a | b).sum())

    def iou(self) -> dict[str, float | None]:
        return {
            name: (self.intersections[name] / self.unions[name] if self.unions[name] else None)
            for name in self.names.values()
        }


def _episode_parity(
    bullet: KeyframeEnv, sapien: KeyframeEnv, seed: int, seconds: dict, masks: _MaskOverlap
) -> dict:
    """One seed on both backends: physics compared episode by episode, rendering with PyBullet's
    states loaded into the SAPIEN scene."""
    start = time.perf_counter()
    ours = run_expert_episode(bullet, seed)
    seconds["pybullet"] += time.perf_counter() - start
    start = time.perf_counter()
    theirs = run_expert_episode(sapien, seed)
    seconds["sapien"] += time.perf_counter() - start
    start_distance, _ = _pose_difference(bullet, ours.dense_states[0], theirs.dense_states[0])
    final_distance, final_angle = _pose_difference(bullet, ours.dense_states[-1], theirs.dense_states[-1])
    for frame in _mask_frames(ours):
        state = ours.dense_states[frame]
        masks.add(bullet.reset_to(state)["seg"], sapien.reset_to(state)["seg"])
    return {
        "seed": seed,
        "success": {"pybullet": ours.success, "sapien": theirs.success},
        "keyframes": {"pybullet": _keyframe_count(bullet, ours), "sapien": _keyframe_count(sapien, theirs)},
        "start_position_difference_m": start_distance,
        "final_position_difference_m": final_distance,
        "final_rotation_difference_deg": final_angle,
        "failure": {"pybullet": ours.info.get("failure"), "sapien": theirs.info.get("failure")},
    }


def _report(
    task: str, episodes: int, image_size: int, per_episode: list[dict], seconds: dict, masks: _MaskOverlap
) -> dict:
    summary = {}
    for backend in ("pybullet", "sapien"):
        summary[backend] = {
            "successes": sum(e["success"][backend] for e in per_episode),
            "success_rate": float(np.mean([e["success"][backend] for e in per_episode])),
            "mean_keyframes": float(np.mean([e["keyframes"][backend] for e in per_episode])),
            "seconds_per_episode": seconds[backend] / episodes,
        }

    def mean(key: str) -> float:
        return float(np.mean([e[key] for e in per_episode]))

    return {
        "task": task,
        "episodes": episodes,
        "seeds": [0, episodes - 1],
        "image_size": image_size,
        **summary,
        "both_succeeded": sum(e["success"]["pybullet"] and e["success"]["sapien"] for e in per_episode),
        "mean_start_position_difference_m": mean("start_position_difference_m"),
        "mean_final_position_difference_m": mean("final_position_difference_m"),
        "mean_final_rotation_difference_deg": mean("final_rotation_difference_deg"),
        "mask_iou": masks.iou(),
        "mask_frames": masks.frames,
        "versions": package_versions(),
        "per_episode": per_episode,
    }


def format_table(reports: list[dict]) -> str:
    lines = [
        "| task | episodes | expert success PyBullet | expert success SAPIEN | "
        "keyframes PyBullet / SAPIEN | final object-pose difference | GT-mask IoU per object |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in sorted(reports, key=lambda r: r["task"]):
        ious = ", ".join(f"{name} {iou:.2f}" for name, iou in r["mask_iou"].items() if iou is not None)
        lines.append(
            f"| `{r['task']}` | {r['episodes']} | {r['pybullet']['successes']}/{r['episodes']} | "
            f"{r['sapien']['successes']}/{r['episodes']} | "
            f"{r['pybullet']['mean_keyframes']:.1f} / {r['sapien']['mean_keyframes']:.1f} | "
            f"{100 * r['mean_final_position_difference_m']:.1f} cm, "
            f"{r['mean_final_rotation_difference_deg']:.1f}° | {ious} |"
        )
    return "\n".join(lines) + "\n"


def write_reports(report: dict, out_dir: str | Path) -> dict[str, Path]:
    """The task's JSON, then the summary table over every task report in the folder."""
    out_dir = Path(out_dir)
    task_path = out_dir / f"{report['task']}.json"
    write_json_atomic(task_path, report)
    reports = [json.loads(p.read_text()) for p in sorted(out_dir.glob("*.json")) if p.name != "summary.json"]
    summary = {r["task"]: {k: v for k, v in r.items() if k != "per_episode"} for r in reports}
    write_json_atomic(out_dir / "summary.json", summary)
    markdown = out_dir / "parity.md"
    write_text_atomic(
        markdown,
        "# Cross-simulator parity: the expert on PyBullet and SAPIEN, same seeds\n\n" + format_table(reports),
    )
    return {"task": task_path, "summary": out_dir / "summary.json", "markdown": markdown}
