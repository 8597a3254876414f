"""The debugger as a user sees it: one recording of each kind served by ``pocr-bench view --web``
and opened in headless Chromium. The screenshot must show the recording, every panel that draws
the camera must still look like the camera frame (not washed out by an overlay, not blank), and
the browser console must report no error but the offline examples list.

Screenshots go to the test's folder, and also to ``$POCR_SCREENSHOTS`` when it is set (the
README's are made so).
"""

import os
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from pocr_bench.demos.reader import read_demos
from pocr_bench.viz import layout

from .recordings import decode_png, read_entities, timed

pytest.importorskip("rerun", reason="rerun-sdk is not installed")
pytest.importorskip("selenium", reason="selenium is not installed (it is in the dev extra)")

from .. import browser  # noqa: E402
from ..planted import close_box_observer, planted_replay_recording, replay_rollout  # noqa: E402
from ..runs import cli_command  # noqa: E402

pytestmark = pytest.mark.slow

if browser.chromium_driver_path() is None:
    if os.environ.get("CI"):
        pytest.fail("chromedriver is missing: .ci/run installs Debian's chromium and chromium-driver")
    pytest.skip("Debian's chromium and chromium-driver are not installed", allow_module_level=True)


def _cli(*args):
    result = subprocess.run(cli_command(*args), capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    return result


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """One folder per recording kind, each with its layout file, and the frames each ends on."""
    root = tmp_path_factory.mktemp("browser")
    data = root / "demos" / "pick_up_cup.h5"
    _cli(
        "collect", "--task", "pick_up_cup", "--num-demos", "2", "--seed", "3", "--out", str(root / "demos"),
        "--image-size", "128", "--rerun", str(root / "collect"), "--no-progress",
    )  # fmt: skip
    for path in sorted((root / "collect").glob("*.rrd"))[1:]:
        path.unlink()  # one demo is enough to look at
    _cli("segcheck", "--data", str(data), "--where", "felzenszwalb", "--rerun", str(root / "segcheck"))
    _, demos = read_demos(data)
    _, replayed = replay_rollout(
        data, "felzenszwalb", root / "rollout" / "pick_up_cup-seed0.rrd", demo_index=1
    )
    observer, env, box, slot = close_box_observer(root / "close_box")
    try:
        _, replay = planted_replay_recording(
            observer, env, box, slot, root / "replay" / "close_box-seed1000000.rrd"
        )
    finally:
        env.close()
    return root, {
        "collect": demos[0].rgb[-2:],
        "segcheck": demos[-1].rgb[-2:],
        "rollout": replayed.rgb[-2:],
        "replay": last_frames_of_trees(replay),
    }


def last_frames_of_trees(path) -> list[np.ndarray]:
    """The camera frame each tree of a replay recording ends on (what the viewer shows at the end)."""
    rows = read_entities(path)
    frames = []
    for tree in layout.replay_trees(layout.layout_slots(next(Path(path).parent.glob("*.rbl")))):
        blobs = timed(rows[f"{tree}/camera/rgb"], "EncodedImage:blob")
        frames.append(cv2.cvtColor(decode_png(blobs[max(blobs)][0]), cv2.COLOR_BGR2RGB))
    return frames


@pytest.fixture(scope="module")
def driver():
    chromium = browser.browser()
    yield chromium
    chromium.quit()


def camera_views(kind: str, num_slots: int) -> int:
    """How many panels of a kind's layout draw the camera and are shown at once (one per tab set;
    a replay recording has a tab set per tree)."""
    views = layout.views(kind, num_slots)
    if kind == "replay":
        trees = layout.replay_trees(num_slots)
        tabbed = {f"{tree}: {name}" for tree in trees for name in layout.REPLAY_TABS}
        shown = [v for name, v in views.items() if any(p.endswith(layout.RGB) for p in v.contents)]
        return len([v for v in shown if v.name not in tabbed]) + len(trees)
    tabbed = set(layout.SEGMENTATION_TABS)
    shown = [v for name, v in views.items() if layout.RGB in v.contents and name not in tabbed]
    return len(shown) + bool(tabbed & set(views))


@pytest.mark.parametrize("kind", ["collect", "segcheck", "rollout", "replay"])
def test_each_recording_kind_opens_readable_in_a_real_browser(recordings, driver, kind, tmp_path):
    root, last_frames = recordings
    folder = root / kind

    expected = camera_views(kind, layout.layout_slots(next(folder.glob("*.rbl"))))
    image, panels, errors = browser.shoot(
        driver, folder, [np.asarray(f) for f in last_frames[kind]], expected
    )
    shot = tmp_path / f"{kind}.png"
    cv2.imwrite(str(shot), image[..., ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if os.environ.get("POCR_SCREENSHOTS"):
        Path(os.environ["POCR_SCREENSHOTS"]).mkdir(parents=True, exist_ok=True)
        shutil.copy(shot, Path(os.environ["POCR_SCREENSHOTS"]) / shot.name)
    assert panels, f"the viewer shows no recording (screenshot: {shot})"
    assert len(panels) == expected, (
        f"{len(panels)} of the layout's {expected} camera panels show the camera (screenshot: {shot})"
    )
    problems = [p.problem() for p in panels if p.problem()]
    assert not problems, f"{'; '.join(problems)} (screenshot: {shot})"
    assert not errors, f"the browser console reports errors: {errors}"


def test_the_checks_fail_on_a_washed_out_or_blank_panel():
    """The judge itself: a frame under an opaque background overlay, or a blank page, fails."""
    rng = np.random.default_rng(0)
    frame = np.full((128, 128, 3), (170, 140, 100), np.uint8)
    for _ in range(12):  # objects of different colours on a table
        y, x = rng.integers(8, 110, 2)
        frame[y : y + 14, x : x + 14] = rng.integers(0, 255, 3)
    page = np.full((600, 900, 3), 255, np.uint8)
    shown = cv2.resize(frame, (384, 384), interpolation=cv2.INTER_NEAREST)
    page[100:484, 50:434] = shown
    (panel,) = browser.camera_panels(page, [frame], 1)
    assert panel.problem() is None and (panel.x, panel.y) == (50, 100)
    washed = page.copy()
    salmon = np.array((250, 128, 114), np.float32)
    washed[100:484, 50:434] = (0.5 * shown + 0.5 * salmon).astype(np.uint8)
    (panel,) = browser.camera_panels(washed, [frame], 1)
    assert "washed out" in panel.problem()
    assert browser.camera_panels(np.full_like(page, 255), [frame], 1) == []


def test_console_errors_other_than_the_offline_examples_list_are_reported():
    offline = [
        {"level": "SEVERE", "message": "https://app.rerun.io/version/0.46.1/examples_manifest.json - Failed"},
        {"level": "SEVERE", "message": "http://127.0.0.1:1/re_viewer.js TypeError: Failed to fetch\n at x"},
        {"level": "WARNING", "message": "Failed to load examples"},
    ]
    assert browser.console_errors(offline) == []
    broken = offline + [{"level": "SEVERE", "message": "http://127.0.0.1:1/re_viewer.js panic: bad chunk"}]
    assert browser.console_errors(broken) == ["http://127.0.0.1:1/re_viewer.js panic: bad chunk"]
    # A second failed fetch is not explained by the one offline request.
    assert len(browser.console_errors(offline + offline[1:2])) == 1
