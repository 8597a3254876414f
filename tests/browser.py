"""A real browser on the web viewer: serve recordings with ``pocr-bench view --web``, open them in
headless Chromium through selenium, and read the screenshot back.

What a screenshot must show is checked against the recording's own camera frames: each panel
that draws the camera is found by matching the frames into the screenshot at every scale, and
is then judged by how much of it still looks like the frame (an opaque overlay or a coloured
background class leaves little that does); a blank panel is not found at all.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass

import cv2
import numpy as np
from selenium import webdriver
from selenium.common.exceptions import TimeoutException
from selenium.webdriver.chrome.options import Options
from selenium.webdriver.chrome.service import Service

WINDOW = (1600, 1000)
VIEWER_START_S = 60
# The page asks app.rerun.io for its examples list; offline that fails, and the viewer logs the
# failed request and the fetch error it raises. Offline its web-font stylesheet fails to load too
# (the viewer draws with the font it bundles). Nothing else may be an error.
OFFLINE_EXAMPLES = re.compile(r"app\.rerun\.io/.*examples_manifest")
OFFLINE_FONTS = re.compile(r"^https://fonts\.googleapis\.com/\S+ - Failed to load resource: net::ERR_")
FETCH_FAILED = "TypeError: Failed to fetch"
MATCH_SCALE = 4  # the first search runs on a screenshot shrunk this much
MIN_MATCH = 0.6  # normalised correlation of a panel with a camera frame, in grey
SAME_PIXEL = 16  # a pixel looks like the frame's when no channel is further off than this
MIN_LIKE_FRAME = 0.5  # share of a camera panel's pixels that must look like the frame
SHIFT_PX = 2  # how far off a frame pixel may be drawn (a 128-pixel frame is drawn about 2.3x)


def chromium_driver_path() -> str | None:
    return shutil.which("chromedriver")


@dataclass
class Panel:
    """Where a camera frame was found in a screenshot, and how much of it looks like the frame.
    A blank or one-colour panel is never found: the match needs the frame's structure."""

    x: int
    y: int
    size: int
    correlation: float
    like_frame: float

    def problem(self) -> str | None:
        if self.like_frame < MIN_LIKE_FRAME:
            return (
                f"the camera panel at ({self.x}, {self.y}) is washed out: {self.like_frame:.0%} of its "
                f"pixels look like the camera frame (at least {MIN_LIKE_FRAME:.0%} must)"
            )
        return None


def _best_match(screen_grey: np.ndarray, frame_grey: np.ndarray, sizes) -> tuple[float, int, int, int]:
    best = (-1.0, 0, 0, 0)
    for size in sizes:
        if size > min(screen_grey.shape):
            break
        template = cv2.resize(frame_grey, (size, size), interpolation=cv2.INTER_AREA)
        scores = cv2.matchTemplate(screen_grey, template, cv2.TM_CCOEFF_NORMED)
        _, score, _, (x, y) = cv2.minMaxLoc(scores)
        if score > best[0]:
            best = (float(score), x, y, size)
    return best


def _looks_like(shown: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """Per pixel, whether ``shown`` has the frame's colour there or within SHIFT_PX of it: the
    viewer's upscaling may place a frame pixel's edge a pixel or two off ours, which on a textured
    table would otherwise read as an overlay."""
    like = np.zeros(shown.shape[:2], bool)
    for dy in range(-SHIFT_PX, SHIFT_PX + 1):
        for dx in range(-SHIFT_PX, SHIFT_PX + 1):
            moved = np.roll(frame, (dy, dx), axis=(0, 1))
            like |= np.abs(shown - moved).max(-1) <= SAME_PIXEL
    return like


def camera_panels(screenshot: np.ndarray, frames: list[np.ndarray], count: int) -> list[Panel]:
    """The ``count`` best places where one of the square RGB ``frames`` is drawn in an RGB
    ``screenshot``, best first; a place found with too low a correlation ends the list. Panels
    may show different frames (a replay recording's trees end at different steps)."""
    screen = screenshot.copy()
    noise = np.random.default_rng(0)
    panels = []
    greys = [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in frames]
    for _ in range(count):
        grey = cv2.cvtColor(screen, cv2.COLOR_RGB2GRAY)
        small = cv2.resize(grey, None, fx=1 / MATCH_SCALE, fy=1 / MATCH_SCALE, interpolation=cv2.INTER_AREA)
        coarse = [
            (_best_match(small, g, range(24, min(small.shape), 3)), index) for index, g in enumerate(greys)
        ]
        (score, x, y, size), index = max(coarse, key=lambda c: c[0][0])
        if score < MIN_MATCH:
            break
        # Refine at full resolution around the coarse match.
        pad = 3 * MATCH_SCALE
        x0, y0 = max(x * MATCH_SCALE - pad, 0), max(y * MATCH_SCALE - pad, 0)
        span = size * MATCH_SCALE + 2 * pad
        window = grey[y0 : y0 + span + pad, x0 : x0 + span + pad]
        sizes = range(max(size * MATCH_SCALE - pad, 8), size * MATCH_SCALE + pad + 1)
        score, dx, dy, side = _best_match(window, greys[index], sizes)
        x, y = x0 + dx, y0 + dy
        shown = screenshot[y : y + side, x : x + side].astype(np.int16)
        frame = cv2.resize(frames[index], (side, side), interpolation=cv2.INTER_NEAREST).astype(np.int16)
        like = float(_looks_like(shown, frame).mean())
        panels.append(Panel(x, y, side, score, like))
        # The next search finds another panel. Noise, not black: a black square under the panel's
        # bright header strip has a frame's sky-over-table structure, and would be found again.
        screen[y : y + side, x : x + side] = noise.integers(0, 256, (side, side, 3), dtype=np.uint8)
    return panels


def console_errors(entries: list[dict]) -> list[str]:
    """The browser console's errors, less the offline examples list and the fetch error it raises."""
    severe = [e["message"] for e in entries if e.get("level") == "SEVERE"]
    offline = sum(bool(OFFLINE_EXAMPLES.search(m)) for m in severe)
    errors = []
    for message in severe:
        if OFFLINE_EXAMPLES.search(message) or OFFLINE_FONTS.search(message):
            continue
        if FETCH_FAILED in message and offline:
            offline -= 1
            continue
        errors.append(message.splitlines()[0][:300])
    return errors


def serve(folder) -> tuple[subprocess.Popen, str]:
    """``pocr-bench view FOLDER --web`` and the URL it prints."""
    viewer = subprocess.Popen(
        [sys.executable, "-m", "pocr_bench.cli", "view", str(folder), "--web"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    deadline = time.monotonic() + VIEWER_START_S
    said = []
    while time.monotonic() < deadline:
        line = viewer.stdout.readline()
        if not line:
            break
        said.append(line)
        found = re.search(r"serving .* at (http://\S+)", line)
        if found:
            return viewer, found.group(1)
    viewer.kill()
    raise RuntimeError("pocr-bench view --web printed no URL: " + "".join(said)[-500:])


def browser():
    options = Options()
    for argument in (
        "--headless=new",
        "--no-sandbox",  # CI runs as root
        "--disable-dev-shm-usage",
        "--use-angle=swiftshader",  # WebGL on the CPU
        "--enable-unsafe-swiftshader",
        f"--window-size={WINDOW[0]},{WINDOW[1]}",
    ):
        options.add_argument(argument)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(options=options, service=Service(chromium_driver_path()))


def screenshot(driver) -> np.ndarray:
    png = driver.get_screenshot_as_png()
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[..., ::-1].copy()


def _look(driver, frames: list[np.ndarray], count: int):
    """A screenshot and its camera panels; None while the page's renderer is too busy to answer
    (chromedriver gives up after 10 s when SwiftShader shares a loaded CPU)."""
    try:
        image = screenshot(driver)
    except TimeoutException:
        return None
    return image, camera_panels(image, frames, count)


def shoot(driver, folder, frames: list[np.ndarray], count: int, timeout_s: float = 480.0):
    """Serve ``folder``, open it in ``driver``, and wait until ``count`` camera panels show one of
    ``frames`` (or ``timeout_s`` passes). Returns the last screenshot, its panels and the console's
    errors since the page was opened."""
    viewer, url = serve(folder)
    try:
        driver.get_log("browser")  # what an earlier page logged is not this one's
        driver.get(url)
        deadline = time.monotonic() + timeout_s
        seen = None
        while time.monotonic() < deadline:
            time.sleep(2)
            seen = _look(driver, frames, count) or seen
            if seen and len(seen[1]) == count and all(p.problem() is None for p in seen[1]):
                time.sleep(2)  # let the last textures arrive, then judge what the user sees
                seen = _look(driver, frames, count) or seen
                break
        if seen is None:
            raise RuntimeError(f"the browser's renderer answered no screenshot in {timeout_s:.0f} s")
        return seen[0], seen[1], console_errors(driver.get_log("browser"))
    finally:
        viewer.terminate()
        viewer.wait(timeout=30)
