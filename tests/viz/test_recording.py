"""A recording that cannot be written: an OS error naming it, and no staging file left."""

import errno

import pytest

from pocr_bench.viz import recording


def test_a_recording_that_fails_to_close_leaves_no_staging_file(tmp_path, monkeypatch):
    def full_disk(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    rec = recording.Recording(tmp_path / "demo.rrd", {1: "cup"}, 2, kind="rollout")
    monkeypatch.setattr(recording, "save_blueprint", full_disk)
    with pytest.raises(OSError, match="No space left"):
        rec.close()
    assert list(tmp_path.iterdir()) == []


def test_a_recording_whose_writer_stopped_is_an_os_error_naming_it(tmp_path, monkeypatch):
    rec = recording.Recording(tmp_path / "demo.rrd", {1: "cup"}, 2, kind="rollout")

    def stopped():
        raise RuntimeError("File-writer thread shut down prematurely")

    monkeypatch.setattr(rec.stream, "flush", stopped)
    with pytest.raises(OSError) as error:
        rec.close()
    assert error.value.filename == str(tmp_path / "demo.rrd") and "rerun could not write it" in str(
        error.value
    )
    assert list(tmp_path.iterdir()) == []
