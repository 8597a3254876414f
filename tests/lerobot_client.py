"""Run with the Python of a LeRobot environment: LeRobot's own loader reads an export, frame for
frame against the demo file, and LeRobot's ACT trains a few steps on it. Prints a JSON summary;
any mismatch raises.

    python lerobot_client.py DEMOS.h5 EXPORT REPO_ID STEPS
"""

import json
import sys
from pathlib import Path

import h5py
import numpy as np
import torch


def compare(source: Path, root: Path, repo_id: str) -> dict:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: PLC0415 - only LeRobot's own environment has lerobot

    dataset = LeRobotDataset(repo_id, root=root)
    compared = 0
    with h5py.File(source, "r") as f:
        data = f["data"]
        names = sorted(data, key=lambda name: int(name[len("demo_") :]))
        assert dataset.meta.total_episodes == len(names), (dataset.meta.total_episodes, len(names))
        index = 0
        for episode, name in enumerate(names):
            demo = data[name]
            for t in range(len(demo["actions"])):
                frame = dataset[index]
                assert int(frame["episode_index"]) == episode and int(frame["frame_index"]) == t
                # LeRobot hands images back as float CHW in 0..1, from the lossless PNGs it stored.
                image = (frame["observation.images.front"].permute(1, 2, 0).numpy() * 255).round()
                np.testing.assert_array_equal(image.astype(np.uint8), demo["obs/rgb"][t])
                np.testing.assert_array_equal(frame["observation.segmentation"].numpy(), demo["obs/seg"][t])
                np.testing.assert_array_equal(frame["observation.state"].numpy(), demo["obs/proprio"][t])
                np.testing.assert_array_equal(frame["action"].numpy(), demo["actions"][t])
                assert bool(frame["observation.is_keyframe"]) == bool(demo["is_keyframe"][t])
                assert frame["task"] == dataset.meta.tasks.index[0]
                index += 1
                compared += 1
        assert len(dataset) == compared
    return {"frames": compared, "episodes": len(names), "task": dataset.meta.tasks.index[0]}


def train_act(root: Path, repo_id: str, steps: int) -> list[float]:
    """ACT from scratch (no pretrained backbone), action chunks short enough for keyframe episodes."""
    from lerobot.configs.types import FeatureType  # noqa: PLC0415 - only LeRobot's own environment has lerobot
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata  # noqa: PLC0415 - only LeRobot's own environment has lerobot
    from lerobot.datasets.utils import dataset_to_policy_features  # noqa: PLC0415 - only LeRobot's own environment has lerobot
    from lerobot.policies.act.configuration_act import ACTConfig  # noqa: PLC0415 - only LeRobot's own environment has lerobot
    from lerobot.policies.act.modeling_act import ACTPolicy  # noqa: PLC0415 - only LeRobot's own environment has lerobot
    from lerobot.policies.factory import make_pre_post_processors  # noqa: PLC0415 - only LeRobot's own environment has lerobot

    torch.manual_seed(0)
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    used = ("observation.images.front", "observation.state", "action")
    features = dataset_to_policy_features({key: meta.features[key] for key in used})
    config = ACTConfig(
        input_features={k: v for k, v in features.items() if v.type is not FeatureType.ACTION},
        output_features={k: v for k, v in features.items() if v.type is FeatureType.ACTION},
        chunk_size=2,
        n_action_steps=2,
        pretrained_backbone_weights=None,
        dim_model=64,
        dim_feedforward=128,
        n_encoder_layers=1,
        n_decoder_layers=1,
        use_vae=False,
        device="cpu",
    )
    policy = ACTPolicy(config)
    preprocess, _ = make_pre_post_processors(config, dataset_stats=meta.stats)
    dataset = LeRobotDataset(
        repo_id, root=root, delta_timestamps={"action": [i / meta.fps for i in range(config.chunk_size)]}
    )
    loader = torch.utils.data.DataLoader(dataset, batch_size=4, shuffle=True)
    optimiser = torch.optim.AdamW(policy.parameters(), lr=1e-4)
    losses = []
    policy.train()
    while len(losses) < steps:
        for batch in loader:
            loss, _ = policy.forward(preprocess(batch))
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            losses.append(float(loss.detach()))
            if len(losses) == steps:
                break
    return losses


if __name__ == "__main__":
    source, root, repo_id, steps = sys.argv[1:]
    summary = compare(Path(source), Path(root), repo_id)
    summary["act_losses"] = train_act(Path(root), repo_id, int(steps))
    print(json.dumps(summary))
