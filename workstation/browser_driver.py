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
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np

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
TIMEOUT_MS = 30_000
X_ARROW_RGB = np.array([255, 32, 96])  # drei PivotControls' x axis, #ff2060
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
    def click(self, label: str) -> None:
        """Click the button whose text is label (or starts with it: "STOP" finds "STOP (Space)")."""
        found = self.page.evaluate(
            """(label) => {
                const buttons = [...document.querySelectorAll('button')];
                const b = buttons.find(b => b.textContent.trim() === label)
                    || buttons.find(b => b.textContent.trim().startsWith(label));
                if (!b) return false;
                b.click();
                return true;
            }""",
            label,
        )
        if not found:
            raise LookupError(f"no button {label!r}")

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

    def type_into(self, label: str, text: str) -> None:
        """Type text into the input labelled label (replacing what is there) and press Enter."""
        field = self.page.locator(f"[id='{self._input_id(label)}']")
        field.fill(text, force=True)
        field.press("Enter")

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
                return centre, direction
            time.sleep(0.5)
        raise LookupError("the grip handle's x arrow is not on screen")

    def drag_x(self, moved: Callable[[], float], distance_m: float, step_px: float = 6.0, hold_s: float = 0.0) -> float:
        """Press the mouse on the handle's x arrow and move it along the arrow until moved() (m, read from
        the status) reaches distance_m; hold it there hold_s, then release. Returns moved() at release."""
        centre, direction = self.find_x_arrow()
        mouse = self.page.mouse
        mouse.move(*centre)
        mouse.down()
        position = centre.copy()
        deadline = time.monotonic() + 30.0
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
