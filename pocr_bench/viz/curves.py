"""A run's training curves as TensorBoard event files: ``tensorboard --logdir runs/<name>``.

Each run of a sweep writes to ``<out>/tensorboard/<run>/`` (``pick_up_cup__pocr_gt-effnet__seed0__demos100``:
task, method, seed and demo count, so a sweep's runs sit side by side): the training loss, the
mean of every :data:`~pocr_bench.learn.train.LOSS_WINDOW` steps, and each evaluation's success
rate on the task and on its generalisation variant. The files are a view of the run, not part of
its row or hash. A run redone after it was stopped starts its folder afresh, so no curve holds
two attempts.
"""

from __future__ import annotations

import shutil
from pathlib import Path

CURVES_FOLDER = "tensorboard"
LOSS_TAG = "train/loss"


def success_tag(task: str) -> str:
    return f"success/{task}"


def curves_dir(out: Path, run_name: str) -> Path:
    return Path(out) / CURVES_FOLDER / run_name


class TrainingCurves:
    """The event files of one run, opened empty (whatever an earlier, stopped attempt left is
    removed first)."""

    def __init__(self, folder: Path, label: str):
        from torch.utils.tensorboard import SummaryWriter  # noqa: PLC0415 (start-up: TensorBoard only for a run)

        folder = Path(folder)
        if folder.is_symlink() or folder.is_file():
            folder.unlink()
        elif folder.is_dir():
            shutil.rmtree(folder)
        self.folder = folder
        self.writer = SummaryWriter(str(folder))
        self.writer.add_text("run", label, 0)

    def loss(self, step: int, value: float) -> None:
        self.writer.add_scalar(LOSS_TAG, value, step)

    def success(self, step: int, task: str, rate: float) -> None:
        self.writer.add_scalar(success_tag(task), rate, step)

    def close(self) -> None:
        self.writer.close()  # flushes
