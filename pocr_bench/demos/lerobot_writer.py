"""A pocr-bench demo file as a LeRobotDataset (format v3.0), written by LeRobot's own writer.

``pocr-bench export --format lerobot`` runs this file with the Python of an environment that has
LeRobot: LeRobot's pins conflict with pocr-bench's, so it usually lives in an environment of its
own (``pocr-bench lerobot-env``). Besides LeRobot it needs only h5py and numpy, and it imports
nothing of pocr-bench; pocr-bench has checked the demo file before it runs.

    python lerobot_writer.py DEMOS.h5 OUT REPO_ID TASK_TEXT

Each stored frame of a demo (every keyframe, and every 10th frame of the 20 Hz trajectory before
the last keyframe) is a frame of the episode; its action is the next keyframe. The frames are
not evenly spaced in time, so the dataset's ``fps`` is nominal (``NOMINAL_FPS``: 20 Hz over 10),
and ``meta/pocr_bench.json`` gives each frame's index in the dense trajectory.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import h5py
import numpy as np

NOMINAL_FPS = 2
STATE_NAMES = ["x", "y", "z", "qx", "qy", "qz", "qw", "gripper_open"]  # end-effector pose + gripper


def features(image_size: int, objects: dict[str, str]) -> dict:
    side = (image_size, image_size)
    return {
        "observation.images.front": {
            "dtype": "image",
            "shape": (3, *side),
            "names": ["channels", "height", "width"],
        },
        "observation.state": {"dtype": "float32", "shape": (8,), "names": STATE_NAMES},
        # Ground-truth masks: each pixel's object id (0: background), the ids named in
        # meta/pocr_bench.json (and here, for a reader of info.json alone).
        "observation.segmentation": {
            "dtype": "int32",
            "shape": side,
            "names": ["height", "width"],
            "object_ids": objects,
        },
        "observation.is_keyframe": {"dtype": "bool", "shape": (1,), "names": None},
        "action": {"dtype": "float32", "shape": (8,), "names": STATE_NAMES},
    }


def write(source: Path, out: Path, repo_id: str, task_text: str) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: PLC0415 (optional: LeRobot's own env)

    with h5py.File(source, "r") as f:
        data = f["data"]
        attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in data.attrs.items()}
        objects = json.loads(attrs["objects"])
        image_size = int(attrs["image_size"])
        dataset = LeRobotDataset.create(
            repo_id,
            fps=NOMINAL_FPS,
            features=features(image_size, objects),
            root=out,
            robot_type="franka_panda",
            use_videos=False,
        )
        names = sorted(data, key=lambda name: int(name[len("demo_") :]))
        dense_frames = {}
        for name in names:
            demo = data[name]
            rgb, seg = demo["obs/rgb"][()], demo["obs/seg"][()]
            state, actions = demo["obs/proprio"][()], demo["actions"][()]
            keyframe = demo["is_keyframe"][()]
            for t in range(len(rgb)):
                dataset.add_frame(
                    {
                        "observation.images.front": rgb[t],
                        "observation.state": state[t].astype(np.float32),
                        "observation.segmentation": seg[t].astype(np.int32),
                        "observation.is_keyframe": np.array([bool(keyframe[t])]),
                        "action": actions[t].astype(np.float32),
                        "task": task_text,
                    }
                )
            dataset.save_episode()
            dense_frames[name] = demo["frame_index"][()].tolist()
        dataset.finalize()
    provenance = {
        "source": source.name,
        "task": attrs["task"],
        "task_digest": attrs.get("task_digest"),
        "backend": attrs["backend"],
        "image_size": image_size,
        "collection_seed": int(attrs["seed"]),
        "keyframe_rule": attrs.get("keyframe_rule"),
        "object_ids": objects,
        "fps": f"nominal: {NOMINAL_FPS} (the stored frames of a 20 Hz trajectory, not evenly spaced)",
        "episodes": names,
        "dense_frame_index": dense_frames,
    }
    (out / "meta" / "pocr_bench.json").write_text(json.dumps(provenance, indent=2) + "\n")


if __name__ == "__main__":
    source, out, repo_id, task_text = sys.argv[1:]
    write(Path(source), Path(out), repo_id, task_text)
