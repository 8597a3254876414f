"""Randomly initialised models saved in each official checkpoint's own format, so the real
loaders are tested on the files a user would bring without the weights being obtainable here."""

import torch
from torchvision.models import resnet50

from pocr_bench.what import weights as W
from pocr_bench.what.liv import clip_rn50_visual

OFFICIAL = ("imagenet", "r3m", "liv")


def random_resnet50():
    torch.manual_seed(0)
    net = resnet50(weights=None)
    # Non-trivial BatchNorm statistics, so a loader that dropped buffers would be caught.
    for module in net.modules():
        if isinstance(module, torch.nn.BatchNorm2d):
            module.running_mean.uniform_(-0.1, 0.1)
            module.running_var.uniform_(0.5, 1.5)
    return net


def save_official(name, weights_dir):
    """A random model saved in the model's official checkpoint format; returns the expected
    state dict of the encoder's network."""
    path = W.checkpoint_path(name, weights_dir)
    path.parent.mkdir(parents=True, exist_ok=True)
    if name == "imagenet":
        state = random_resnet50().state_dict()
        torch.save(state, path)
        return {k: v for k, v in state.items() if not k.startswith("fc.")}
    if name == "r3m":
        net = random_resnet50()
        net.fc = torch.nn.Identity()
        state = net.state_dict()
        checkpoint = {f"module.convnet.{k}": v for k, v in state.items()}
        checkpoint["module.lang_enc.weight"] = torch.randn(4, 4)
        checkpoint["module.lang_rew.0.bias"] = torch.randn(4)
        torch.save({"r3m": checkpoint}, path)
        return state
    if name == "liv":
        torch.manual_seed(1)
        state = clip_rn50_visual().state_dict()
        checkpoint = {f"module.model.visual.{k}": v for k, v in state.items()}
        checkpoint["module.model.token_embedding.weight"] = torch.randn(8, 4)
        checkpoint["module.model.transformer.resblocks.0.ln_1.weight"] = torch.randn(4)
        torch.save({"liv": checkpoint}, path)
        return state
    raise AssertionError(name)
