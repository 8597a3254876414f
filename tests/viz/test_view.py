"""`pocr-bench view`: the viewer binds to localhost only, sends no analytics, takes free ports,
dies with the command, and says what is wrong in one line; `--help` does not import rerun."""

import os
import re
import shutil
import socket
import subprocess
import sys
import time

import pytest

from pocr_bench.errors import UsageError
from pocr_bench.viz import view as viewer
from pocr_bench.viz.view import viewer_command

from ..runs import cli_command

pytest.importorskip("rerun", reason="rerun-sdk is not installed")


def _run_cli(*args, env=None):
    return subprocess.run(cli_command(*args), capture_output=True, text=True, timeout=120, env=env)


def test_help_does_not_import_rerun():
    code = (
        "import sys; from pocr_bench.cli import build_parser; "
        "build_parser().format_help(); print('rerun' in sys.modules)"
    )
    assert (
        subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, check=True
        ).stdout.strip()
        == "False"
    )


def test_bad_rerun_and_view_arguments_are_one_line(tmp_path):
    afile = tmp_path / "file.txt"
    afile.write_text("x")
    for args, fragment in (
        (["collect", "--task", "pick_up_cup", "--rerun", str(afile)], "is a file"),
        (["view", str(tmp_path / "missing.rrd")], "does not exist"),
        (["view", str(afile)], "is not a rerun recording"),
        (["view", str(tmp_path)], "holds no .rrd recordings"),
    ):
        result = _run_cli(*args)
        assert result.returncode == 2 and result.stderr.count("\n") == 1 and fragment in result.stderr, (
            args,
            result.stderr,
        )
    assert os.listdir(tmp_path) == ["file.txt"]


def test_view_without_a_display_says_what_to_run(collected):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    result = _run_cli("view", str(collected / "rerun"), env=env)
    assert result.returncode == 0, result.stderr
    assert (
        "--web" in result.stdout and "rerun " in result.stdout and "pocr-bench-collect.rbl" in result.stdout
    )


def test_view_names_a_damaged_recording_and_serves_the_rest(collected, tmp_path):
    """Rerun's own reader takes every recording whole before it is served: a truncated one and
    one of junk after a real header are each named in one line."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    folder = tmp_path / "rerun"
    shutil.copytree(collected / "rerun", folder)
    good = sorted(folder.glob("*.rrd"))
    data = good[0].read_bytes()
    (folder / "truncated.rrd").write_bytes(data[: len(data) // 2])
    (folder / "junk.rrd").write_bytes(data[:16] + b"x" * 4096)
    os.mkfifo(folder / "fifo.rrd")  # reading it would wait for a writer forever
    result = _run_cli("view", str(folder), env=env)
    assert result.returncode == 0, result.stderr
    warnings = [line for line in result.stderr.splitlines() if line.startswith("pocr-bench: warning:")]
    assert any("fifo.rrd is not a regular file; it is not served" in w for w in warnings), warnings
    warnings = [w for w in warnings if "fifo.rrd" not in w]
    assert len(warnings) == 2 and all("is damaged" in w and "not served" in w for w in warnings)
    assert any("truncated.rrd" in w and "footer" in w for w in warnings)
    assert any("junk.rrd" in w and "cannot be decoded" in w for w in warnings)
    assert all(p.name in result.stdout for p in good)  # the command it says to run serves the rest
    assert all(name not in result.stdout for name in ("truncated.rrd", "junk.rrd", "fifo.rrd"))
    for name in ("truncated.rrd", "junk.rrd"):
        alone = _run_cli("view", str(folder / name), env=env)
        assert alone.returncode == 2 and "is damaged" in alone.stderr.splitlines()[-1]
    alone = _run_cli("view", str(folder / "fifo.rrd"), env=env)
    assert alone.returncode == 2 and "is not a regular file" in alone.stderr.splitlines()[-1]


def test_viewer_binds_to_localhost_only(collected):
    files = sorted((collected / "rerun").glob("*.rrd"))
    for web in (False, True):
        command = viewer_command(files, web)
        assert command[command.index("--bind") + 1] == "127.0.0.1"
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    server = subprocess.Popen(
        cli_command("view", str(files[0]), "--web", "--web-port", str(port)),
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not _listening(port):
            time.sleep(0.2)
        addresses = _listening(port)
        assert addresses == {"127.0.0.1"}, addresses
    finally:
        os.killpg(server.pid, 15)
        server.wait(timeout=10)


def _listening(port: int) -> set[str]:
    """Addresses with a listening TCP socket on ``port`` (IPv4 and IPv6)."""
    found = set()
    for table, size in (("/proc/net/tcp", 8), ("/proc/net/tcp6", 32)):
        if not os.path.exists(table):
            continue
        for line in open(table).readlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            address, hex_port = local.split(":")
            if state == "0A" and int(hex_port, 16) == port:
                found.add(
                    socket.inet_ntop(socket.AF_INET, bytes.fromhex(address)[::-1]) if size == 8 else address
                )
    return found


def _serve_once(files, home, extra_env) -> str:
    """Serve one recording with `pocr-bench view --web` under a fresh home folder until its web
    port listens, then stop it; returns what the viewer printed."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if k not in ("CI", "POCR_RERUN_ANALYTICS")}
    env.update(
        HOME=str(home),
        XDG_CONFIG_HOME=str(home / ".config"),
        XDG_DATA_HOME=str(home / ".local/share"),
        **extra_env,
    )
    server = subprocess.Popen(
        cli_command("view", str(files[0]), "--web", "--web-port", str(port)),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not _listening(port):
            time.sleep(0.2)
        assert _listening(port), "the viewer never listened"
    finally:
        os.killpg(server.pid, 15)
        output = server.communicate(timeout=10)
    return "".join(output)


def test_the_viewer_sends_no_analytics_unless_the_user_opts_in(collected, tmp_path):
    """rerun prints its usage-data notice and writes its analytics config on a first start; the
    opted-in run shows that this test would see both."""
    files = sorted((collected / "rerun").glob("*.rrd"))
    quiet = _serve_once(files, tmp_path / "default", {})
    assert "usage data" not in quiet, quiet
    assert not (tmp_path / "default" / ".config" / "rerun" / "analytics.json").exists()
    opted_in = _serve_once(files, tmp_path / "opted_in", {"POCR_RERUN_ANALYTICS": "1"})
    assert (
        "usage data" in opted_in and (tmp_path / "opted_in" / ".config" / "rerun" / "analytics.json").exists()
    ), opted_in


def test_two_viewers_take_free_ports_and_print_the_ones_they_serve(collected):
    files = sorted((collected / "rerun").glob("*.rrd"))
    servers = [
        subprocess.Popen(
            cli_command("view", str(files[0]), "--web"),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        for _ in range(2)
    ]
    try:
        ports = []
        for server in servers:
            line = server.stdout.readline()  # printed once the viewer listens
            web, grpc = re.search(
                r"http://127\.0\.0\.1:(\d+)/\?url=rerun%2Bhttp%3A%2F%2F127\.0\.0\.1%3A(\d+)", line
            ).groups()
            ports += [int(web), int(grpc)]
        assert len(set(ports)) == 4, ports
        for port in ports:
            assert _listening(port) == {"127.0.0.1"}, (port, ports)
        # A port that is taken is refused up front, naming the option that sets it.
        result = _run_cli("view", str(files[0]), "--web", "--port", str(ports[1]))
        assert result.returncode == 2 and f"port {ports[1]} on 127.0.0.1 is in use" in result.stderr
        assert "pass another --port" in result.stderr and result.stderr.count("\n") == 1
    finally:
        for server in servers:
            os.killpg(server.pid, 15)
            server.communicate(timeout=10)


@pytest.mark.parametrize("stop", ["terminate", "kill"])
def test_a_stopped_view_leaves_no_viewer_behind(collected, stop):
    """`kill` on `pocr-bench view --web` alone (not its process group) stops the viewer it serves;
    so does `kill -9`, which gives `view` no chance to stop anything (a parent-death signal)."""
    files = sorted((collected / "rerun").glob("*.rrd"))
    server = subprocess.Popen(
        cli_command("view", str(files[0]), "--web"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    line = server.stdout.readline()
    web, grpc = map(int, re.search(r"127\.0\.0\.1:(\d+)/\?url=.*%3A(\d+)%2Fproxy", line).groups())
    assert _listening(web) and _listening(grpc)
    getattr(server, stop)()
    server.communicate(timeout=30)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and (_listening(web) or _listening(grpc)):
        time.sleep(0.2)
    assert not _listening(web) and not _listening(grpc), f"the viewer outlived `pocr-bench view` ({stop})"


def test_a_viewer_that_dies_at_start_is_one_line_with_its_error(collected, monkeypatch):
    dying = [
        sys.executable,
        "-c",
        "import sys; print('Error: no GPU adapter found', file=sys.stderr); sys.exit(1)",
    ]
    monkeypatch.setattr(viewer, "viewer_command", lambda *args, **kwargs: dying)
    with pytest.raises(
        UsageError, match="the rerun viewer stopped as it started: Error: no GPU adapter found"
    ):
        viewer.view(collected / "rerun", web=True)
