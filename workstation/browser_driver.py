"""The web UI driven in headless Chromium, as an operator would: for the browser tests, the README's
screenshot and the UI-load benchmark.

Debian's chromium with Python playwright (never `playwright install`). Clicks go through the DOM
(`page.evaluate`): playwright's click() waits for rendered frames, and the software renderer draws
a few frames a second while poses stream. The grip handle is dragged with the real mouse: it is
found in a screenshot by its x arrow's colour (drei's PivotControls, #ff2060) and moved along that
arrow until the status shows the handle where it should be.
"""

from __future__ import annotations

import io
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import mujoco
import numpy as np

import models
from workstation.status import Snapshot, StatusBox

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)
VIEWPORT = {"width": 1280, "height": 800}
TIMEOUT_MS = 90_000  # the software renderer on a loaded 2-core machine can take tens of seconds per screenshot
X_ARROW_RGB = np.array([255, 32, 96])  # drei PivotControls' x axis, #ff2060
SERVE_START_S = 60.0  # pip-installed imports of pinocchio and MuJoCo, twice (two processes), on a loaded machine
PANEL_LEFT_FRACTION = 0.68  # the control panel covers the canvas right of this (fixed layout, "large")


@contextmanager
def chromium() -> Iterator[object]:
    """A headless Chromium (playwright Browser), closed on exit."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_ARGS))
        try:
            yield browser
        finally:
            browser.close()


class Operator:
    """One browser tab on the UI."""

    def __init__(self, browser, url: str) -> None:
        self.context = browser.new_context(viewport=VIEWPORT)
        self.page = self.context.new_page()
        self.page.set_default_timeout(TIMEOUT_MS)
        self.page.goto(url)
        self.page.wait_for_selector("text=Take control")

    def close(self) -> None:
        """Close the tab (the browser's websocket closes with it)."""
        self.context.close()

    # -- the panel -------------------------------------------------------------------------------
    def click(self, label: str, wait_s: float = 10.0) -> float:
        """Click the button whose text is label (or starts with it: "STOP" finds "STOP (Space)"), waiting up to
        wait_s for it to appear; returns when the browser clicked it (time.time() s: the page's clock is this
        machine's)."""
        deadline = time.monotonic() + wait_s
        while (clicked := self._click(label)) is None and time.monotonic() < deadline:
            time.sleep(0.1)
        if clicked is None:
            raise LookupError(f"no button {label!r}")
        return clicked / 1000.0

    def _click(self, label: str) -> float | None:
        return self.page.evaluate(
            """(label) => {
                const buttons = [...document.querySelectorAll('button')];
                const b = buttons.find(b => b.textContent.trim() === label)
                    || buttons.find(b => b.textContent.trim().startsWith(label));
                if (!b) return null;
                const at = Date.now();
                b.click();
                return at;
            }""",
            label,
        )

    def wait_for_text(self, text: str, timeout_s: float = 30.0) -> None:
        """Wait until the page shows text."""
        self.page.wait_for_selector(f"text={text}", timeout=1000 * timeout_s)

    def _input_id(self, label: str) -> str:
        element_id = self.page.evaluate(
            """(label) => {
                const l = [...document.querySelectorAll('label')].find(l => l.textContent.trim() === label);
                return l ? l.htmlFor : null;
            }""",
            label,
        )
        if not element_id:
            raise LookupError(f"no input labelled {label!r}")
        return element_id

    def set_checkbox(self, label: str, on: bool) -> None:
        """Check or uncheck the checkbox labelled label."""
        self.page.evaluate(
            """([id, on]) => { const i = document.getElementById(id); if (i.checked !== on) i.click(); }""",
            [self._input_id(label), on],
        )

    def checkbox(self, label: str) -> tuple[bool, bool]:
        """(checked, disabled) of the checkbox labelled label."""
        return tuple(
            self.page.evaluate(
                "(id) => { const i = document.getElementById(id); return [i.checked, i.disabled]; }",
                self._input_id(label),
            )
        )

    def disabled(self, label: str) -> bool:
        """Whether the input or button labelled label is disabled."""
        return self.page.evaluate(
            """(label) => {
                const l = [...document.querySelectorAll('label')].find(l => l.textContent.trim() === label);
                if (l) return document.getElementById(l.htmlFor).disabled;
                const b = [...document.querySelectorAll('button')].find(b => b.textContent.trim() === label);
                return b ? b.disabled : null;
            }""",
            label,
        )

    def open_folder(self, label: str) -> None:
        """Expand the panel's folder titled label if it is collapsed (its controls are hidden until then)."""
        found = self.page.evaluate(
            """(label) => {
                const header = [...document.querySelectorAll('div')].find(
                    d => d.style.cursor === 'pointer' && d.textContent.trim() === label);
                if (!header) return false;
                if (header.nextElementSibling.getAttribute('aria-hidden') === 'true') header.click();
                return true;
            }""",
            label,
        )
        if not found:
            raise LookupError(f"no folder {label!r}")

    def _field(self, label: str):
        """The typed-into input of the control labelled label (a text field, or a slider's number box)."""
        self._input_id(label)  # raises if there is no such label
        return (
            self.page.locator("label", has_text=label)
            .locator("xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]")
            .locator("input:not([type=hidden])")
            .first
        )

    def type_into(self, label: str, text: str) -> None:
        """Type text into the input labelled label (replacing what is there) and press Enter."""
        field = self._field(label)
        field.fill(text)
        field.press("Enter")

    def set_slider(self, label: str, value: float) -> None:
        """Type value into the number field beside the slider labelled label (as an operator would)."""
        self.type_into(label, f"{value:g}")

    def notifications(self) -> str:
        """The text of the notifications shown."""
        return self.page.evaluate(
            "() => [...document.querySelectorAll('.mantine-Notification-root')].map(n => n.textContent).join('\\n')"
        )

    # -- the 3D view -------------------------------------------------------------------------------
    def screenshot(self, path: str | None = None) -> np.ndarray:
        """The page as an (h, w, 3) uint8 array (and a PNG at path, if given)."""
        import matplotlib.image

        png = self.page.screenshot(path=path)
        image = matplotlib.image.imread(io.BytesIO(png), format="png")
        return (255 * image[..., :3]).astype(np.uint8) if image.dtype != np.uint8 else image[..., :3]

    def find_x_arrow(self, tries: int = 20) -> tuple[np.ndarray, np.ndarray]:
        """The grip handle's x arrow on screen: (a point on it, its unit direction toward +x), pixels."""
        for _ in range(tries):
            image = self.screenshot()
            canvas = image[:, : int(PANEL_LEFT_FRACTION * image.shape[1])]
            close = np.abs(canvas.astype(int) - X_ARROW_RGB).max(axis=2) < 40
            ys, xs = np.nonzero(close)
            if len(xs) > 20:
                points = np.stack([xs, ys], axis=1).astype(float)
                centre = points.mean(axis=0)
                _, _, axes = np.linalg.svd(points - centre, full_matrices=False)
                direction = axes[0] if axes[0][0] >= 0 else -axes[0]  # the camera looks along +y: +x is right
                # Grab the arrow's outer part: at its root the red x-plane slider sits beside the thin shaft,
                # and the mean of all the red pixels falls between the two, where a press orbits the camera.
                along = (points - centre) @ direction
                return points[along >= np.quantile(along, 0.6)].mean(axis=0), direction
            time.sleep(0.5)
        raise LookupError("the grip handle's x arrow is not on screen")

    def drag_x(self, moved: Callable[[], float], distance_m: float, step_px: float = 8.0, hold_s: float = 0.0) -> float:
        """Press the mouse on the handle's x arrow and move it along the arrow until moved() (m, read from
        the status) reaches distance_m; hold it there hold_s, then release. Returns moved() at release."""
        centre, direction = self.find_x_arrow()
        mouse = self.page.mouse
        mouse.move(*centre)
        mouse.down()
        position = centre.copy()
        deadline = time.monotonic() + 90.0  # a starved software renderer takes a second or two per mouse move
        while moved() < distance_m and time.monotonic() < deadline:
            position += step_px * direction
            mouse.move(*position)
            time.sleep(0.05)
        end = time.monotonic() + hold_s
        while time.monotonic() < end:
            time.sleep(0.05)
        reached = moved()
        mouse.up()
        return reached

    def press_mouse_on_x_arrow(self, steps: int, step_px: float = 6.0) -> None:
        """Grab the handle and move it `steps` steps along +x, leaving the button pressed (a drag in progress)."""
        centre, direction = self.find_x_arrow()
        mouse = self.page.mouse
        mouse.move(*centre)
        mouse.down()
        for k in range(1, steps + 1):
            mouse.move(*(centre + k * step_px * direction))
            time.sleep(0.05)


def free_port() -> int:
    """A free TCP port on loopback."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Served:
    """A running `workstation serve`: its URL, process, output lines and status."""

    url: str
    process: subprocess.Popen
    lines: list[str]
    status: StatusBox

    def read(self) -> Snapshot:
        """The status snapshot the server published last (an AssertionError if none yet)."""
        snapshot = self.status.read()
        assert snapshot is not None, "no status published"
        return snapshot

    def wait(self, condition, timeout_s: float = 30.0, what: str = "", poll_s: float = 0.02) -> Snapshot:
        """The first snapshot (read every poll_s) for which condition holds; an AssertionError after timeout_s."""
        s = self.status.wait(condition, timeout_s, poll_s)
        if s is not None:
            return s
        s = self.read()
        state = f"stage {s.stage}, upper {s.upper_body_enabled}, base {s.base_enabled}, estop {s.estop}"
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}: {state}; log: {self.lines[-3:]}")

    def wait_for_line(self, *texts: str, timeout_s: float = 5.0) -> str:
        """The first output line holding any of texts, waiting up to timeout_s for one (an AssertionError
        after that)."""
        deadline = time.monotonic() + timeout_s
        while True:
            found = next((line for line in list(self.lines) if any(text in line for text in texts)), None)
            if found is not None:
                return found
            if time.monotonic() > deadline:
                raise AssertionError(f"no output line with any of {texts} in {timeout_s} s; log: {self.lines[-5:]}")
            time.sleep(0.05)

    def stop(self, sig: int = signal.SIGINT) -> tuple[int, float]:
        """Signal the server; (exit code, seconds it took to exit)."""
        self.status.close()
        start = time.monotonic()
        self.process.send_signal(sig)
        try:
            code = self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            raise
        return code, time.monotonic() - start


def serve(*args: str, scene: str = "slope8") -> Served:
    """Start `workstation serve` (with args, on `scene`) on a free loopback port, as a user starts it, and wait
    for its URL and its status in shared memory."""
    process = subprocess.Popen(
        [sys.executable, "-m", "workstation.cli", "serve", "--port", str(free_port()), "--scene", scene, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: list[str] = []
    url = name = None
    deadline = time.monotonic() + SERVE_START_S
    for line in process.stdout:
        lines.append(line.rstrip())
        if m := re.search(r"serving Dreamer on (http://\S+)", line):
            url = m.group(1)
        if m := re.search(r"status in shared memory (\S+)", line):
            name = m.group(1)
            break
        if time.monotonic() > deadline:
            break
    assert url and name, f"serve did not start: {lines}"
    threading.Thread(target=lambda: lines.extend(x.rstrip() for x in process.stdout), daemon=True).start()
    nq = mujoco.MjModel.from_xml_path(str(models.scene_path(scene))).nq
    return Served(url, process, lines, StatusBox(nq, name=name, track=False))
