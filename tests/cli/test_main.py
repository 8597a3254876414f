"""The command line's entry point: an OS error met while working is one line and exit status 2."""

import errno

from pocr_bench import cli
from pocr_bench.demos import dataset


def test_an_os_error_met_while_working_is_one_line(tmp_path, monkeypatch, capsys):
    """A full disk (or any OS error) after the arguments were checked: one line naming the path
    and the error, exit status 2, no traceback."""

    def full_disk(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "close_box.h5"))

    monkeypatch.setattr(dataset, "collect", full_disk)
    assert cli.main(["collect", "--task", "close_box", "--out", str(tmp_path), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "close_box.h5: No space left on device (ENOSPC)" in err
