"""The weights manager: missing, corrupt and wrong checkpoints refused in one line, checksums
(pinned or trusted on first use), downloads, `verify`."""

import hashlib
import io
import os
import pickle
import subprocess
import sys
import urllib.error

import numpy as np
import pytest
import torch
from torchvision.models import resnet18

from pocr_bench.errors import UsageError
from pocr_bench.what import build_encoder
from pocr_bench.what import weights as W

from ..checkpoints import random_resnet50


def _one_line_naming(error, path, problem):
    message = str(error.value)
    assert "\n" not in message
    assert str(path) in message
    assert problem in message
    assert "pocr-bench weights download" in message or "copy" in message
    assert isinstance(error.value, UsageError)


@pytest.mark.parametrize("name", ["imagenet", "r3m", "liv"])
def test_missing_file(tmp_path, name):
    with pytest.raises(W.WeightsError) as error:
        build_encoder(name, weights_dir=tmp_path, device="cpu")
    _one_line_naming(error, W.checkpoint_path(name, tmp_path), "missing")
    assert error.value.problem == "missing"


@pytest.mark.parametrize("name", ["imagenet", "r3m", "liv"])
def test_corrupt_file(tmp_path, name):
    path = W.checkpoint_path(name, tmp_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    with pytest.raises(W.WeightsError) as error:
        build_encoder(name, weights_dir=tmp_path, device="cpu")
    _one_line_naming(error, path, "corrupt")


def _resnet18_state():
    return resnet18(weights=None).state_dict()


@pytest.mark.parametrize(
    "name, checkpoint",
    [
        ("imagenet", lambda: _resnet18_state()),
        (
            "r3m",
            lambda: {
                "r3m": {
                    f"module.convnet.{k}": v for k, v in _resnet18_state().items() if not k.startswith("fc.")
                }
            },
        ),
        ("r3m", lambda: _resnet18_state()),  # a plain state dict, not R3M's {"r3m": ...}
        (
            "r3m",
            lambda: {
                "r3m": {
                    "module.convnet.conv1.weight": torch.zeros(64, 3, 7, 7),
                    "module.critic.w": torch.zeros(1),
                }
            },
        ),
        ("liv", lambda: {"liv": {f"module.model.visual.{k}": v for k, v in _resnet18_state().items()}}),
        ("liv", lambda: {"liv": {"module.model.token_embedding.weight": torch.zeros(2, 2)}}),
    ],
)
def test_wrong_architecture(tmp_path, name, checkpoint):
    path = W.checkpoint_path(name, tmp_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(checkpoint(), path)
    with pytest.raises(W.WeightsError) as error:
        build_encoder(name, weights_dir=tmp_path, device="cpu")
    _one_line_naming(error, path, "wrong architecture")


def test_wrong_shapes_are_wrong_architecture(tmp_path):
    state = random_resnet50().state_dict()
    state["fc.weight"] = torch.zeros(10, 2048)
    state["fc.bias"] = torch.zeros(10)
    path = W.checkpoint_path("imagenet", tmp_path)
    torch.save(state, path)
    with pytest.raises(W.WeightsError, match="wrong architecture.*fc"):
        build_encoder("imagenet", weights_dir=tmp_path, device="cpu")


def test_weights_dir_resolution(tmp_path, monkeypatch):
    monkeypatch.delenv("POCR_WEIGHTS_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert W.weights_dir() == tmp_path / "xdg" / "pocr-bench" / "weights"
    monkeypatch.setenv("POCR_WEIGHTS_DIR", str(tmp_path / "env"))
    assert W.weights_dir() == tmp_path / "env"
    assert W.weights_dir(tmp_path / "flag") == tmp_path / "flag"


def test_registry_covers_official_files():
    names = {f.relpath for entry in W.REGISTRY.values() for f in entry.files}
    for expected in (
        "sam_vit_b_01ec64.pth",
        "sam_vit_l_0b3195.pth",
        "sam_vit_h_4b8939.pth",
        "resnet50-0676ba61.pth",
        "r3m_50/model.pt",
        "r3m_50/config.yaml",
        "liv/resnet50/model.pt",
        "liv/resnet50/config.yaml",
        "dinov2_vits14_pretrain.pth",
    ):
        assert expected in names


def test_status_reports_presence_and_checksums(tmp_path):
    rows = {row["name"]: row for row in W.status(tmp_path)}
    assert set(rows) == set(W.REGISTRY)
    for name, row in rows.items():
        if name != "effnet":
            assert not row["present"] and row["checksum"] == "missing"
            assert str(tmp_path) in row["path"] and "pocr-bench weights download" in row["how"]
    assert rows["effnet"]["present"] and rows["effnet"]["checksum"] == "pinned: sha256 prefix ok"

    junk = np.random.default_rng(1).integers(0, 256, 1000, dtype=np.uint8).tobytes()
    (tmp_path / "resnet50-0676ba61.pth").write_bytes(junk)
    (tmp_path / "sam_vit_b_01ec64.pth").write_bytes(junk)
    (tmp_path / "dinov2_vits14_pretrain.pth").write_bytes(junk)
    (tmp_path / "r3m_50").mkdir()
    (tmp_path / "r3m_50" / "model.pt").write_bytes(junk)
    rows = {row["name"]: row for row in W.status(tmp_path)}
    assert rows["imagenet"]["present"] and rows["imagenet"]["checksum"] == "pinned: sha256 prefix MISMATCH"
    assert rows["sam_vit_b"]["present"] and rows["sam_vit_b"]["checksum"] == "pinned: md5 prefix MISMATCH"
    assert (
        rows["dinov2_vits14"]["present"]
        and rows["dinov2_vits14"]["checksum"] == W.Checksum.NOT_RECORDED.value
    )
    assert rows["r3m"]["present"]  # config.yaml is published beside it but not needed to load


def test_checksum_state_accepts_a_matching_prefix(tmp_path):
    path = tmp_path / "file.pth"
    path.write_bytes(b"some bytes")
    digest = hashlib.sha256(b"some bytes").hexdigest()
    assert (
        W.checksum_state(path, W.WeightFile("file.pth", None, "sha256", digest[:8])) is W.Checksum.PINNED_OK
    )
    assert (
        W.checksum_state(path, W.WeightFile("file.pth", None, "sha256", "00000000"))
        is W.Checksum.PINNED_MISMATCH
    )


def test_verify_flags_corrupt_files(tmp_path, official_dir):
    root, _ = official_dir
    results = {r["name"]: r for r in W.verify(root)}
    assert results["liv"]["ok"] and results["liv"]["loads"] and results["r3m"]["ok"]
    assert results["imagenet"]["hash"] == "pinned: sha256 prefix MISMATCH" and not results["imagenet"]["ok"]
    assert results["effnet"]["ok"]
    (tmp_path / "dinov2_vits14_pretrain.pth").write_bytes(b"not a checkpoint")
    bad = {r["name"]: r for r in W.verify(tmp_path)}["dinov2_vits14"]
    assert bad["loads"] is False and not bad["ok"] and "corrupt" in bad["problem"]


class _Response(io.BytesIO):
    headers = {"Content-Type": "application/octet-stream"}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def test_download_failure_is_one_line(tmp_path, monkeypatch):
    def refuse(request, timeout=None):
        raise urllib.error.URLError("Name or service not known")

    monkeypatch.setattr(W.urllib.request, "urlopen", refuse)
    with pytest.raises(W.WeightsError) as error:
        W.download("imagenet", tmp_path)
    message = str(error.value)
    assert "\n" not in message and "imagenet" in message and "download.pytorch.org" in message
    assert str(tmp_path / "resnet50-0676ba61.pth") in message and "copy" in message
    assert list(tmp_path.iterdir()) == []  # no temporary file left behind


def test_download_checks_hash_then_renames(tmp_path, monkeypatch):
    payload = io.BytesIO()
    torch.save({"w": torch.arange(3.0)}, payload)
    monkeypatch.setattr(
        W.urllib.request, "urlopen", lambda request, timeout=None: _Response(payload.getvalue())
    )

    with pytest.raises(W.WeightsError, match="sha256 starts with .* expected 0676ba61"):
        W.download("imagenet", tmp_path)
    assert not (tmp_path / "resnet50-0676ba61.pth").exists() and list(tmp_path.iterdir()) == []

    (path,) = W.download("dinov2_vits14", tmp_path)  # no published checksum: must still load
    assert path == tmp_path / "dinov2_vits14_pretrain.pth"
    assert torch.equal(torch.load(path, weights_only=True)["w"], torch.arange(3.0))
    # No staging file is left; the digest is recorded at download (trust on first use).
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([path.name, W.FIRST_USE_DIGESTS])
    assert W.checksum_state(path, W.get("dinov2_vits14").files[0]) is W.Checksum.AS_RECORDED


def test_download_rejects_web_pages(tmp_path, monkeypatch):
    class Page(_Response):
        headers = {"Content-Type": "text/html; charset=utf-8"}

    monkeypatch.setattr(
        W.urllib.request, "urlopen", lambda request, timeout=None: Page(b"<html>quota</html>")
    )
    with pytest.raises(W.WeightsError, match="drive.google.com.*web page"):
        W.download("liv", tmp_path)
    assert not W.checkpoint_path("liv", tmp_path).exists()


def test_import_is_light(tmp_path):
    code = (
        "import sys, pocr_bench.what, pocr_bench.what.weights as W; W.status(); print('torch' in sys.modules)"
    )
    env = {**os.environ, "POCR_WEIGHTS_DIR": str(tmp_path)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    assert out.stdout.strip() == "False"


def _saved(path, tensors: dict) -> bytes:
    buffer = io.BytesIO()
    torch.save(tensors, buffer)
    path.write_bytes(buffer.getvalue())
    return buffer.getvalue()


def test_unpublished_checkpoints_are_trusted_on_first_use(tmp_path):
    entry = W.get("dinov2_vits14")
    path = W.file_path(entry, entry.files[0], tmp_path)
    brought = _saved(path, {"the file a user brought": torch.zeros(2)})
    assert W.checksum_state(path, entry.files[0]) is W.Checksum.NOT_RECORDED
    digests = W.checkpoint_digests("dinov2_vits14", tmp_path)  # a run's first use records it
    assert list(digests.values()) == [__import__("hashlib").sha256(brought).hexdigest()]
    assert W.checksum_state(path, entry.files[0]) is W.Checksum.AS_RECORDED
    _saved(path, {"swapped for another file": torch.ones(2)})
    assert W.checksum_state(path, entry.files[0]) is W.Checksum.CHANGED
    with pytest.raises(W.WeightsError, match="not the file first used"):
        W.checkpoint_digests("dinov2_vits14", tmp_path)


def test_a_file_refused_as_a_checkpoint_is_not_trusted_on_first_use(tmp_path):
    """A pickle payload is refused and its digest is not recorded: the genuine file copied in
    afterwards is then the first use."""
    entry = W.get("dinov2_vits14")
    path = W.file_path(entry, entry.files[0], tmp_path)
    path.write_bytes(pickle.dumps({"weights": print}))  # a Python object, not tensors
    with pytest.raises(W.WeightsError, match="corrupt"):
        W.checkpoint_digests("dinov2_vits14", tmp_path)
    assert W.recorded_digest(path) is None
    genuine = _saved(path, {"blocks.0.weight": torch.zeros(2)})
    digests = W.checkpoint_digests("dinov2_vits14", tmp_path)
    assert list(digests.values()) == [__import__("hashlib").sha256(genuine).hexdigest()]
    assert W.checksum_state(path, entry.files[0]) is W.Checksum.AS_RECORDED
