"""SAPIEN's Vulkan driver: the private Debian source it is installed from, one line when it is
missing, and the ManiSkill asset folder in the project cache."""

import json
import os
import subprocess

import pytest

from pocr_bench.errors import UsageError
from pocr_bench.sim import vulkan

from ..runs import cli_command


def test_backports_source_is_derived_from_the_machines_own_entries(tmp_path):
    (tmp_path / "sources.list.d").mkdir()
    (tmp_path / "sources.list.d" / "debian.sources").write_text(
        "Types: deb\n# a comment\nURIs: file:///srv/mirror/debian\nSuites: bookworm bookworm-updates\n"
        "Components: main\n"
        "Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg\n\n"
        "Types: deb\nURIs: file:///srv/mirror/debian-security\nSuites: bookworm-security\nComponents: main\n"
    )
    text = vulkan.private_sources("bookworm", tmp_path)
    assert "URIs: file:///srv/mirror/debian\n" in text
    assert "Suites: bookworm bookworm-backports\n" in text
    assert "Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg" in text
    assert "debian-security" not in text


def test_backports_source_from_a_one_line_sources_list(tmp_path):
    (tmp_path / "sources.list.d").mkdir()
    (tmp_path / "sources.list").write_text(
        "deb [arch=amd64 signed-by=/k.gpg] file:///srv/mirror/debian bookworm main\n"
    )
    text = vulkan.private_sources("bookworm", tmp_path)
    assert "URIs: file:///srv/mirror/debian\n" in text and "Signed-By: /k.gpg" in text


def test_no_debian_source_is_a_usage_error(tmp_path):
    (tmp_path / "sources.list.d").mkdir()
    with pytest.raises(UsageError, match="no Debian 'bookworm' entry"):
        vulkan.private_sources("bookworm", tmp_path)


def test_without_a_vulkan_driver_sapien_fails_with_one_line(tmp_path):
    icd = tmp_path / "missing_icd.json"
    icd.write_text(
        json.dumps(
            {
                "file_format_version": "1.0.0",
                "ICD": {"library_path": str(tmp_path / "none.so"), "api_version": "1.3.0"},
            }
        )
    )
    env = dict(os.environ, VK_ICD_FILENAMES=str(icd))
    done = subprocess.run(
        cli_command(
            "collect",
            "--task",
            "close_box",
            "--num-demos",
            "1",
            "--backend",
            "sapien",
            "--out",
            str(tmp_path / "demos"),
            "--no-progress",
        ),
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 2, done.stderr
    lines = [line for line in done.stderr.splitlines() if line.startswith("pocr-bench:")]
    assert len(lines) == 1 and "no usable Vulkan driver" in lines[0] and "pocr-bench setup" in lines[0]
    assert not (tmp_path / "demos" / "close_box.h5").exists()


def test_maniskill_asset_folder_is_the_project_cache():
    vulkan.activate()
    assert os.environ["MS_ASSET_DIR"].startswith(str(vulkan.cache_dir()))


# ---------------------------------------------------------------------------------------------
# ManiSkill3 registration


# ---------------------------------------------------------------------------------------------
# Parity
