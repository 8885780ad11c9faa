"""The web UI in a real browser: Debian's chromium driven by playwright against a real `workstation serve`.

The server runs as a user starts it (the command line, in its own process group); the tests read the
robot's status from the same shared memory the UI reads (ground truth included), and act only
through the page: DOM clicks, typed values, and a real mouse drag of the grip handle.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import numpy as np
import pytest

from control_core.core import Stage
from tests import browser_fixtures  # skips this module where no browser is installed
from workstation.browser_driver import Operator, Served, serve
from workstation.status import Snapshot

pytestmark = pytest.mark.slow  # a real browser against the real UI

ACTIVE = list(Stage).index(Stage.ACTIVE)
TIP_DEG = 25.0

browser = browser_fixtures.browser  # the module-scoped fixture


def tilt_deg(s: Snapshot) -> float:
    qx, qy = s.qpos_true[4], s.qpos_true[5]
    return math.degrees(math.acos(max(-1.0, min(1.0, 1 - 2 * (qx * qx + qy * qy)))))


@pytest.fixture(scope="module")
def server() -> Iterator[Served]:
    served = serve()
    yield served
    if served.process.poll() is None:
        code, _ = served.stop()
        assert code == 0, served.lines[-10:]


@pytest.fixture
def controller(server, browser) -> Iterator[Operator]:
    """A browser in control, the robot enabled and active, leading from where it stands."""
    op = Operator(browser, server.url)
    op.click("Take control")
    op.wait_for_text("controlled by you")
    op.click("Reset fault")
    server.wait(lambda s: not s.estop, 10, "STOP cleared")
    op.set_checkbox("Enable upper body", True)
    op.set_checkbox("Enable base", True)
    server.wait(lambda s: s.stage == ACTIVE and s.base_enabled, 30, "the whole-body law active")
    yield op
    op.close()


def test_the_page_shows_the_robot(server, browser, tmp_path):
    op = Operator(browser, server.url)
    try:
        deadline = time.monotonic() + 30
        while True:
            image = op.screenshot(str(tmp_path / "page.png"))
            canvas = image[:, : int(0.65 * image.shape[1])].astype(int)
            # The robot's blue torso and arm (its materials); the floor is grey, the ramp beige, the sky white.
            blue = (canvas[..., 2] - canvas[..., 0] > 60) & (canvas[..., 2] > 120)
            if blue.sum() > 1500 or time.monotonic() > deadline:
                break
            time.sleep(1)
        assert blue.sum() > 1500, f"{blue.sum()} robot-blue pixels in the 3D view"
    finally:
        op.close()


def test_a_drag_of_the_handle_leads_the_base_and_stop_disables_every_drive(server, controller):
    op = controller
    op.set_checkbox("Follow base", False)  # the arrow stays where the screenshot found it
    start = server.read()
    x0, hand0 = start.qpos_true[0], start.hand.copy()

    def handle_ahead() -> float:
        g = server.read().grip_point
        return float(g[0] - hand0[0]) if np.isfinite(g[0]) else 0.0

    reached = op.drag_x(handle_ahead, 0.3, hold_s=1.0)
    assert reached >= 0.3, f"the handle {reached:.3f} m ahead at the release (0: the grip had ended)"
    moved = server.wait(lambda s: s.qpos_true[0] - x0 >= 0.2, 15, "the base 0.2 m forward")
    assert tilt_deg(moved) < 5.0
    server.wait(lambda s: np.isnan(s.grip_point).all(), 5, "the pull ended at the release")
    clicked = op.click("STOP")
    s = server.wait(lambda s: not s.enable.any(), 5, "every drive disabled", poll_s=0.001)
    latency = time.time() - clicked
    print(f"STOP: every drive disabled {1e3 * latency:.0f} ms after the click")
    assert latency < 0.1, f"STOP took {1e3 * latency:.0f} ms from the click"
    assert s.estop
    time.sleep(2.0)
    after = server.read()
    assert tilt_deg(after) < 5.0 and abs(after.qpos_true[0] - s.qpos_true[0]) < 0.05, "upright, held by the brakes"


def test_a_second_browser_watches_and_cannot_change_anything(server, browser, controller):
    watcher = Operator(browser, server.url)
    try:
        watcher.wait_for_text("controlled by browser")
        assert watcher.checkbox("Enable upper body") == (True, True), "checked, disabled"
        for label in ("Reset fault", "Switch", "Run", "Defaults", "Release"):
            assert watcher.disabled(label), label
        before = server.read()
        watcher.click("Take control")
        watcher.wait_for_text("it must Release first")
        watcher.set_checkbox("Enable upper body", False)
        watcher.click("Reset fault")
        watcher.click("Switch")
        time.sleep(1.0)
        after = server.read()
        assert after.intent_seq == before.intent_seq, "no intent changed"
        assert after.upper_body_enabled and after.base_enabled
    finally:
        watcher.close()


def test_a_gain_slider_reaches_the_core_and_bad_values_are_refused(server, controller):
    op = controller
    op.open_folder("Gains")
    op.click("Defaults")
    server.wait(lambda s: abs(s.gain("com.kp") - 180.0) < 1.0, 10, "the COM's default effective gain (120 x 1.5)")
    op.set_slider("COM kp (1/s^2)", 150.0)
    # Led by the hand the COM runs 1.5 times the operator's kp: the status shows what the task runs.
    server.wait(lambda s: abs(s.gain("com.kp") - 225.0) < 1.0, 10, "effective COM kp 225")
    seq = server.read().intent_seq
    op.type_into("Gain entry", "com.kp nan")
    op.click("Apply")
    op.wait_for_text("com.kp = nan: expected a finite number in [0, 1000] 1/s^2")
    op.type_into("Gain entry", "hand.kv 500")
    op.click("Apply")
    op.wait_for_text("hand.kv = 500.0: expected a finite number in [0, 200] 1/s")
    time.sleep(0.5)
    s = server.read()
    assert s.intent_seq == seq and abs(s.gain("com.kp") - 225.0) < 1.0, "nothing changed"
    assert s.stage == ACTIVE, "the loop kept running"


def test_closing_the_controlling_browser_mid_drag_ends_the_pull(server, controller):
    op = controller
    op.set_checkbox("Follow base", False)
    op.press_mouse_on_x_arrow(steps=8)
    held = server.wait(lambda s: np.isfinite(s.grip_point).all(), 20, "the handle gripped")
    assert held.stage == ACTIVE
    time.sleep(0.5)
    assert np.isfinite(server.read().grip_point).all(), "a held drag stays gripped while the browser answers"
    op.close()
    server.wait(lambda s: np.isnan(s.grip_point).all(), 2, "the pull ended")
    # The UI ended it: by the disconnect or, where that comes late, by the pings going unanswered (it logs
    # which, after the release). Without either, its keepalive would hold the grip.
    server.wait_for_line("left: grip released", "stopped answering during a drag: grip released", timeout_s=2.0)
    time.sleep(2.0)
    s = server.read()
    assert s.stage == ACTIVE and s.enable.all() and tilt_deg(s) < 5.0, "still balancing"
    assert np.linalg.norm(s.com_error) < 0.01


def test_switching_to_vcan_shows_why_and_leaves_the_robot_disabled_on_no_link(server, controller):
    op = controller
    op.open_folder("Link")
    op.type_into("Topology file", "vcan")
    op.click("Switch")
    op.click("Confirm switch")
    op.wait_for_text("vcan: bus base: cannot open socketcan:vcan0: the kernel has no CAN sockets (AF_CAN")
    s = server.wait(lambda s: not s.link_open, 10, "no link")
    assert not s.enable.any()
    op.wait_for_text("link none")
    op.type_into("Topology file", "direct")
    op.click("Switch")
    op.click("Confirm switch")
    server.wait(lambda s: s.link_open and not s.upper_body_enabled, 20, "back on the direct link, disabled")
