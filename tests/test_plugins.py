"""A user's own parts, from a package of their own: found through entry points, run in a sweep,
hashed with their version; a broken or clashing plugin is named and left out."""

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

PACKAGE = Path(__file__).parent / "plugin_package"


def _package(root: Path, name: str, module: str) -> Path:
    """A one-module plugin package ``name`` whose module body is ``module``."""
    folder = root / name
    (folder / name).mkdir(parents=True)
    (folder / name / "__init__.py").write_text(textwrap.dedent(module))
    (folder / "pyproject.toml").write_text(
        textwrap.dedent(
            f"""
            [build-system]
            requires = ["setuptools>=61"]
            build-backend = "setuptools.build_meta"
            [project]
            name = "{name.replace("_", "-")}"
            version = "1.0"
            [project.entry-points."pocr_bench.plugins"]
            {name} = "{name}"
            [tool.setuptools]
            packages = ["{name}"]
            """
        )
    )
    return folder


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The toy plugin, a plugin that fails to import and one that takes a built-in name, installed
    by pip into a folder of their own (the project's environment is left as it was)."""
    root = tmp_path_factory.mktemp("plugins")
    sources = [shutil.copytree(PACKAGE, root / "toy")]  # pip builds in the tree: a copy keeps tests/ clean
    sources.append(_package(root, "broken_plugin", "import a_module_nobody_has\n"))
    sources.append(
        _package(
            root,
            "clashing_plugin",
            """
            from pocr_bench.registry import ENCODERS

            @ENCODERS.register("toy-unique-name", output_dim=1, weights=None)
            class First:  # registered, then taken back when the next one is refused
                pass

            @ENCODERS.register("effnet", output_dim=1, weights=None)
            class Impostor:
                pass
            """,
        )
    )
    sources.append(_package(root, "exiting_plugin", "import sys\n\nsys.exit(3)\n"))
    sources.append(
        _package(
            root,
            "faulty_plugin",
            """
            import torch

            from pocr_bench.bench.methods import Method
            from pocr_bench.learn.policies import Policy
            from pocr_bench.registry import POLICIES
            from pocr_bench.what.encoder import Encoder, register_encoder

            @register_encoder
            class Short(Encoder):  # declares 6 dimensions and returns 5
                name = "faulty-short"
                output_dim = 6

                @classmethod
                def build(cls, weights_dir=None, device=None, numerics=None):
                    return cls()

                def preprocess(self, x):
                    return x / 255.0

                def embed(self, x):
                    return torch.cat([x.mean((2, 3)), x.std((2, 3))[:, :2]], dim=1)

            @POLICIES.register("faulty_raising", inputs=("slots", "proprio"))
            class Raising(Policy):
                def __init__(self, examples, config, frozen_dim=0, pca_dims=0):
                    super().__init__(examples, config, frozen_dim, pca_dims)
                    self.weight = torch.nn.Parameter(torch.zeros(1))

                def predict(self, x):
                    raise RuntimeError("the plugin's policy cannot predict")

            METHODS = [
                Method("faulty/gt-short", "slots", "faulty-short", where="gt"),
                Method("faulty/gt-raising", "slots", "none", where="gt", policy="faulty_raising"),
            ]
            """,
        )
    )
    malformed = _package(
        root,
        "malformed_tasks_plugin",
        "from pathlib import Path\n\nTASKS = Path(__file__).parent / 'tasks'\n",
    )
    (malformed / "malformed_tasks_plugin" / "tasks").mkdir()
    (malformed / "malformed_tasks_plugin" / "tasks" / "toy_unclosed.toml").write_text(
        "name = 'toy_unclosed\n"
    )
    (malformed / "pyproject.toml").write_text(
        (malformed / "pyproject.toml").read_text()
        + '[tool.setuptools.package-data]\nmalformed_tasks_plugin = ["tasks/*.toml"]\n'
    )
    sources.append(malformed)
    target = root / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation"]
        + ["--target", str(target), *map(str, sources)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(target), os.environ.get("PYTHONPATH", "")])}


def _cli(env, *args, timeout=600):
    return subprocess.run(
        [sys.executable, "-m", "pocr_bench.cli", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=timeout,
    )


def _warnings(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("pocr-bench: warning: plugin")]


def test_a_plugin_s_parts_are_listed_beside_the_built_in_ones(installed):
    result = _cli(installed, "methods")
    assert result.returncode == 0, result.stderr
    assert "toy/gt-colour" in result.stdout and "toy_mean_slots" in result.stdout
    assert "toy-colour" in result.stdout and "effnet" in result.stdout
    assert "toy-unique-name" not in result.stdout  # the clashing plugin is left out whole
    broken, clashing, exiting = _warnings(result.stderr)
    assert "plugin broken_plugin (broken-plugin 1.0) left out: ModuleNotFoundError" in broken
    assert "a_module_nobody_has" in broken
    assert "plugin clashing_plugin (clashing-plugin 1.0) left out" in clashing
    assert "encoder 'effnet' clashes with one already registered" in clashing
    assert "plugin exiting_plugin (exiting-plugin 1.0) left out: SystemExit: 3" in exiting  # not exit 3
    tasks = _cli(installed, "tasks")
    assert tasks.returncode == 0 and "toy_close_box" in tasks.stdout, tasks.stderr
    # A plugin's task file that does not load is one warning; every other task is still there.
    assert "toy_unclosed" not in tasks.stdout
    assert any("task file left out" in w and "toy_unclosed.toml" in w for w in tasks.stderr.splitlines())


def test_a_plugin_s_method_runs_in_a_sweep_and_shows_in_the_table(installed, tmp_path):
    out = tmp_path / "run"
    result = _cli(
        installed,
        "run",
        "--preset",
        "smoke",
        "--tasks",
        "toy_close_box",
        "--methods",
        "state",
        "toy/gt-colour",
        "--out",
        str(out),
        "--no-progress",
        "--workers",
        "1",
        "--rerun-episodes",
        "1",
    )
    assert result.returncode == 0, result.stderr
    rows = {row["method"]: row for row in map(json.loads, map(Path.read_text, (out / "rows").glob("*.json")))}
    toy = rows["toy/gt-colour"]
    assert toy["status"] == "done" and toy["task"] == "toy_close_box"
    assert (
        toy["versions"]["pocr-toy-plugin"] == "0.3.1" and "pocr-toy-plugin" not in rows["state"]["versions"]
    )
    results = (out / "reports" / "results.md").read_text()
    assert "toy/gt-colour" in results
    assert list((out / "rerun").glob("toy_close_box__toy_gt-colour*/*.rrd"))

    # The plugin's version is part of its runs' hashes (and only theirs): a new release redoes them.
    code = textwrap.dedent(
        """
        from pocr_bench.bench import methods
        from pocr_bench.bench.presets import jobs_of, resolve_preset
        from pocr_bench.bench.rows import config_hash
        from pocr_bench.registry import plugins
        preset = resolve_preset("smoke", ["toy_close_box"], ["state", "toy/gt-colour"])
        jobs = jobs_of(preset)
        before = [config_hash(preset.config, job) for job in jobs]
        for name in list(methods._FROM_PLUGIN):
            methods._FROM_PLUGIN[name] = "pocr-toy-plugin 0.4.0"
        after = [config_hash(preset.config, job) for job in jobs]
        print([job.method for job, b, a in zip(jobs, before, after) if b != a])
        """
    )
    changed = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=installed)
    assert changed.returncode == 0, changed.stderr
    assert changed.stdout.strip() == "['toy/gt-colour']"
    manifest = json.loads((out / "manifest.json").read_text())
    assert toy["config_hash"] in manifest["config_hashes"].values()


def test_a_plugin_s_part_that_fails_is_its_run_s_row_and_the_sweep_goes_on(installed, tmp_path):
    out = tmp_path / "run"
    methods = ["--methods", "state", "faulty/gt-short", "faulty/gt-raising", "--workers", "2"]
    common = ["run", "--preset", "smoke", "--tasks", "toy_close_box", "--out", str(out), "--no-progress"]
    result = _cli(installed, *common, *methods)
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    rows = {row["method"]: row for row in map(json.loads, map(Path.read_text, (out / "rows").glob("*.json")))}
    assert rows["state"]["status"] == "done"  # the built-in run beside them, on the other worker
    short, raising = rows["faulty/gt-short"], rows["faulty/gt-raising"]
    assert short["status"] == raising["status"] == "failed"
    assert "a plugin's part failed (faulty-plugin 1.0): ValueError: encoder 'faulty-short'" in short["reason"]
    assert "declares output_dim 6" in short["reason"]
    assert raising["reason"].endswith("RuntimeError: the plugin's policy cannot predict")
    assert f"faulty/gt-raising seed 0: {raising['reason']}" in result.stderr
    results = (out / "reports" / "results.md").read_text()
    assert "failed — a plugin's part failed" in results and "| failed" in results
    # Tried again next time (the plugin may have been mended); the finished run is read back.
    again = _cli(installed, *common, *methods)
    assert again.returncode == 0 and again.stderr.count("a plugin's part failed") == 2, again.stderr
    assert (
        json.loads((out / "rows" / "toy_close_box__state__seed0__demos4.json").read_text()) == rows["state"]
    )
