"""A Vulkan driver for SAPIEN's renderer, installed into the project cache without root.

Debian 12's own Mesa (22.3) lavapipe cannot render for SAPIEN; Mesa 25's lavapipe from the
``<codename>-backports`` suite can. :func:`install_lavapipe` fetches it with ``apt-get download``
from a private source list derived from the machine's own Debian sources (no host is written
anywhere, nothing system-wide changes) and unpacks it under ``<cache>/vulkan``.
:func:`activate` points the Vulkan loader at it before SAPIEN starts, unless a GPU vendor's
driver or the user's own ``VK_ICD_FILENAMES`` is there to use instead.
"""

from __future__ import annotations

import ctypes
import json
import os
import re
import shutil
import subprocess
import warnings
from pathlib import Path

from ..assets.urdf import cache_dir
from ..children import run_child
from ..errors import UsageError
from ..io import remove_stale_staging, staging_path

# Mesa 25 needs a newer libdrm than Debian 12 ships; both come from the backports suite.
BACKPORTED = ("mesa-vulkan-drivers", "libdrm2", "libdrm-amdgpu1")
LIB_SUBDIR = "usr/lib/x86_64-linux-gnu"
ICD_NAME = "pocr_lvp_icd.json"
HOW_TO_INSTALL = (
    "run `pocr-bench setup` to install Mesa's lavapipe into the project cache, "
    "or install your GPU's Vulkan driver"
)


def driver_dir() -> Path:
    # Overridable on its own, so a run with a private asset cache (the tests) finds the driver.
    return Path(os.environ.get("POCR_VULKAN_DIR") or cache_dir() / "vulkan")


def asset_dir() -> Path:
    """ManiSkill's asset folder: the Panda ships in its wheel, everything else is ours."""
    return cache_dir() / "maniskill"


def import_sapien():
    """Import SAPIEN with the project's Vulkan driver and asset folder in place."""
    activate()
    with warnings.catch_warnings():
        # SAPIEN notes it uses its bundled Vulkan loader when the system has none: expected here.
        warnings.simplefilter("ignore")
        import sapien  # noqa: PLC0415 (after activate(): SAPIEN reads the Vulkan set-up as it loads)
    return sapien


def renders() -> bool:
    """Whether SAPIEN finds a Vulkan device to render with."""
    try:
        import_sapien().render.RenderSystem()
    except RuntimeError:
        return False
    return True


def icd_path() -> Path:
    return driver_dir() / ICD_NAME


def vendor_driver_present() -> bool:
    """Whether the system has a GPU's Vulkan driver: an NVIDIA one, or Mesa's for a GPU that is
    actually there (a render node), rather than only a software rasteriser."""
    icds = []
    for folder in ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d"):
        if os.path.isdir(folder):
            icds += [f for f in os.listdir(folder) if f.endswith(".json") and "lvp" not in f]
    if any("nvidia" in f for f in icds):
        return True
    render_nodes = os.path.isdir("/dev/dri") and any(f.startswith("renderD") for f in os.listdir("/dev/dri"))
    return bool(icds) and render_nodes


def activate() -> None:
    """Set the environment SAPIEN reads at import: the driver to use and the asset folder."""
    os.environ.setdefault("MS_ASSET_DIR", str(asset_dir()))
    asset_dir().mkdir(parents=True, exist_ok=True)
    if os.environ.get("VK_ICD_FILENAMES") or vendor_driver_present():
        return
    if icd_path().is_file():
        os.environ["VK_ICD_FILENAMES"] = str(icd_path())
        # The loader resolves lavapipe's libdrm by soname; loading the unpacked one first makes
        # that resolve to it instead of the older system copy.
        libs = driver_dir() / "root" / LIB_SUBDIR
        for name in ("libdrm.so.2", "libdrm_amdgpu.so.1"):
            if (libs / name).exists():
                ctypes.CDLL(str(libs / name), mode=ctypes.RTLD_GLOBAL)


# ------------------------------------------------------------------------------ installing
def _deb822_stanzas(text: str) -> list[dict[str, str]]:
    stanzas, current = [], {}
    for line in text.splitlines() + [""]:
        if line.startswith("#"):
            continue
        if not line.strip():
            if current:
                stanzas.append(current)
            current = {}
            continue
        key, _, value = line.partition(":")
        current[key.strip()] = value.strip()
    return stanzas


def _codename() -> str:
    text = Path("/etc/os-release").read_text() if Path("/etc/os-release").exists() else ""
    match = re.search(r"^VERSION_CODENAME=\"?([a-z]+)", text, re.M)
    if not match:
        raise UsageError(
            "cannot tell the Debian release from /etc/os-release: "
            "install a Vulkan driver (Mesa >= 25 lavapipe or your GPU's) with your system's package manager"
        )
    return match.group(1)


def private_sources(codename: str, apt_dir: Path = Path("/etc/apt")) -> str:
    """A deb822 source list for ``codename`` and its backports, from the system's own entries."""
    entries = []
    for path in sorted(
        (apt_dir / "sources.list.d").glob("*.sources"), key=lambda p: p.name != "debian.sources"
    ):
        if path.is_file():
            entries += [
                s for s in _deb822_stanzas(path.read_text()) if codename in s.get("Suites", "").split()
            ]
    legacy = apt_dir / "sources.list"
    if not entries and legacy.is_file():
        for line in legacy.read_text().splitlines():
            options = re.search(r"\[([^\]]*)\]", line)
            parts = re.sub(r"\[[^\]]*\]", " ", line).split()
            if len(parts) >= 4 and parts[0] == "deb" and parts[2] == codename:
                entry = {"Types": "deb", "URIs": parts[1], "Suites": codename, "Components": "main"}
                signed = re.search(r"signed-by=(\S+)", options.group(1)) if options else None
                if signed:
                    entry["Signed-By"] = signed.group(1)
                entries.append(entry)
    if not entries:
        raise UsageError(
            f"no Debian '{codename}' entry in {apt_dir}/sources.list.d/*.sources or "
            f"{apt_dir}/sources.list to derive a backports source from; "
            "install Mesa >= 25 lavapipe (mesa-vulkan-drivers) yourself"
        )
    stanza = entries[0]
    lines = [
        "Types: deb",
        f"URIs: {stanza['URIs']}",
        f"Suites: {codename} {codename}-backports",
        "Components: main",
    ]
    if "Signed-By" in stanza:
        lines.append(f"Signed-By: {stanza['Signed-By']}")
    return "\n".join(lines) + "\n"


class _Apt:
    def __init__(self, work: Path, sources: str):
        (work / "lists" / "partial").mkdir(parents=True)
        (work / "cache" / "archives" / "partial").mkdir(parents=True)
        (work / "private.sources").write_text(sources)
        self.work = work
        self.options = [
            f"-oDir::Etc::SourceList={work / 'private.sources'}",
            "-oDir::Etc::SourceParts=/dev/null",
            f"-oDir::State::Lists={work / 'lists'}",
            f"-oDir::Cache={work / 'cache'}",
            "-oDebug::NoLocking=1",
        ]
        if os.geteuid() == 0:
            # The private folders are not readable by apt's sandbox user; root downloads itself.
            self.options.append("-oAPT::Sandbox::User=root")

    def run(self, tool: str, *args: str) -> str:
        done = run_child([tool, *self.options, *args], cwd=self.work, capture_output=True, text=True)
        if done.returncode != 0:
            detail = (done.stderr.strip().splitlines() or ["no output"])[-1]
            raise UsageError(
                f"`{tool} {' '.join(args)}` failed ({detail}); "
                "check the network, or install Mesa >= 25 lavapipe (mesa-vulkan-drivers) yourself"
            )
        return done.stdout


def _installed(package: str) -> bool:
    done = subprocess.run(["dpkg-query", "-W", "-f=${Status}", package], capture_output=True, text=True)
    return done.returncode == 0 and "install ok installed" in done.stdout


def _depends(apt: _Apt, spec: str) -> list[str]:
    text = apt.run("apt-cache", "show", "--no-all-versions", spec)
    match = re.search(r"^Depends: (.*)$", text, re.M)
    if not match:
        return []
    # First alternative of each dependency, without version or architecture qualifiers.
    return [re.split(r"[\s(:]", group.split("|")[0].strip())[0] for group in match.group(1).split(",")]


def install_lavapipe(force: bool = False) -> Path:
    """Fetch and unpack Mesa's lavapipe into the cache; returns the ICD file to point Vulkan at."""
    if icd_path().is_file() and not force:
        return icd_path()
    for tool in ("apt-get", "apt-cache", "dpkg", "dpkg-query"):
        if shutil.which(tool) is None:
            raise UsageError(
                f"`{tool}` is not available to fetch Mesa's lavapipe: "
                "install a Vulkan driver (Mesa >= 25 lavapipe or your GPU's) with your system's package manager"
            )
    codename = _codename()
    driver_dir().parent.mkdir(parents=True, exist_ok=True)
    # The work folder is the driver's staging name (with this pid): one left by a setup that was
    # killed is removed here, and apt-get and dpkg die with this process (pocr_bench/children.py).
    remove_stale_staging(driver_dir().parent, driver_dir().name)
    work = staging_path(driver_dir())
    work.mkdir()
    try:
        apt = _Apt(work, private_sources(codename))
        apt.run("apt-get", "update")
        wanted = [f"{p}/{codename}-backports" for p in BACKPORTED]
        # Libraries lavapipe links against that a minimal system may lack (LLVM, xcb, ...).
        queue = [d for d in _depends(apt, wanted[0]) if d not in BACKPORTED]
        seen = set(BACKPORTED)
        while queue:
            package = queue.pop()
            if package in seen:
                continue
            seen.add(package)
            if not _installed(package):
                wanted.append(package)
                queue += _depends(apt, package)
        apt.run("apt-get", "download", *wanted)
        staging = work / "driver"
        (staging / "root").mkdir(parents=True)
        for deb in sorted(work.glob("*.deb")):
            unpacked = run_child(
                ["dpkg", "-x", str(deb), str(staging / "root")], capture_output=True, text=True
            )
            if unpacked.returncode != 0:
                detail = (unpacked.stderr.strip().splitlines() or ["no output"])[-1]
                raise UsageError(
                    f"could not unpack {deb.name} ({detail}): run `pocr-bench setup --force` to download it again"
                )
        library = staging / "root" / LIB_SUBDIR / "libvulkan_lvp.so"
        if not library.is_file():
            raise UsageError(
                f"the downloaded mesa-vulkan-drivers has no {library.name}; install Mesa >= 25 lavapipe yourself"
            )
        manifest = {
            "file_format_version": "1.0.0",
            "ICD": {
                "library_path": str(driver_dir() / "root" / LIB_SUBDIR / library.name),
                "api_version": "1.3.0",
            },
        }
        (staging / ICD_NAME).write_text(json.dumps(manifest, indent=2) + "\n")
        if driver_dir().exists():
            shutil.rmtree(driver_dir())
        staging.rename(driver_dir())
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return icd_path()
