"""Files written and read safely: staged writes, bounded reads, stale staging removed."""

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pocr_bench.demos.dataset import collect
from pocr_bench.io import read_json, remove_stale_staging, remove_stale_staging_under, write_json_atomic


def test_json_from_elsewhere_is_read_only_from_a_regular_file_of_bounded_size(tmp_path):
    fifo = tmp_path / "x.json"
    os.mkfifo(fifo)
    with pytest.raises(ValueError, match="not a regular file"):
        read_json(fifo)  # opening a FIFO would wait for a writer forever
    big = tmp_path / "big.json"
    big.write_text(json.dumps(list(range(1000))))
    with pytest.raises(ValueError, match="larger than 100 bytes"):
        read_json(big, limit=100)
    assert read_json(big) == list(range(1000))
    with pytest.raises(FileNotFoundError):
        read_json(tmp_path / "missing.json")


def test_a_sweep_removes_the_staging_files_of_dead_writers_only(tmp_path):
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    gone, live = int(dead.stdout), os.getpid()
    (tmp_path / "rows").mkdir()
    litter = [tmp_path / "rows" / f".a.json.tmp-{gone}", tmp_path / f".cache.npz.tmp-{gone}.npz"]
    (tmp_path / f".OUT.tmp-{gone}").mkdir()
    (tmp_path / f".OUT.tmp-{gone}" / f".inner.tmp-{gone}").write_text("")
    kept = [tmp_path / "rows" / f".b.json.tmp-{live}", tmp_path / ".x.tmp-notapid", tmp_path / "a.json"]
    for path in litter + kept:
        path.write_text("")
    removed = remove_stale_staging_under(tmp_path)
    assert set(removed) == {*litter, tmp_path / f".OUT.tmp-{gone}"}
    assert all(path.exists() for path in kept) and not any(path.exists() for path in litter)


def test_stale_staging_files_are_removed_at_the_next_start(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".close_box.h5.tmp-{dead.pid}"
    live = tmp_path / f".close_box.h5.tmp-{os.getpid()}"
    stale.write_bytes(b"half a file")
    live.write_bytes(b"another collection, still running")
    assert remove_stale_staging(tmp_path, "close_box.h5") == [stale] and live.exists()
    live.unlink()
    stale.write_bytes(b"half a file")
    collect("close_box", 1, seed=0, out_dir=tmp_path, image_size=32, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["close_box.h5"]


def test_a_failed_json_write_leaves_no_staging_file(tmp_path):
    target = tmp_path / "row.json"
    with pytest.raises(TypeError):
        write_json_atomic(target, {"bad": object()})  # not serialisable
    assert list(tmp_path.iterdir()) == []


def test_a_bare_write_error_names_the_file_it_was_writing(tmp_path, monkeypatch):
    """A full disk met in a plain write (a report) names the file, as the one line must."""

    def full_disk(self, *args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Path, "write_text", full_disk)
    with pytest.raises(OSError) as error:
        write_json_atomic(tmp_path / "report.json", {"a": 1})
    assert error.value.filename == str(tmp_path / "report.json") and error.value.errno == errno.ENOSPC
    assert list(tmp_path.iterdir()) == []
