"""`workstation serve` as a user runs it: with a token taking control asks for it, and Ctrl-C or SIGTERM stops
everything. Each test starts its own server (none of test_browser's is running beside it: two
real-time loops and a software renderer on two cores leave the page no time to load)."""

from __future__ import annotations

import signal

import pytest

from tests import browser_fixtures  # skips this module where no browser is installed
from workstation.browser_driver import Operator, serve

pytestmark = pytest.mark.slow  # the served UI in processes of its own

browser = browser_fixtures.browser  # the module-scoped fixture


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_taking_control_asks_for_the_token_and_a_signal_stops_everything(browser, sig):
    served = serve("--token", "s3cret")
    try:
        op = Operator(browser, served.url)
        op.click("Take control")
        op.wait_for_text("wrong token")
        op.type_into("Token", "s3cret")
        op.click("Take control")
        op.wait_for_text("controlled by you")
        op.set_checkbox("Enable upper body", True)
        served.wait(lambda s: s.upper_body_enabled, 10, "enabled")
    finally:
        code, seconds = served.stop(sig)
    assert code == 0 and seconds < 2.0, (code, seconds, served.lines[-5:])
    assert any("stopped (drives disabled, link closed)" in line for line in served.lines)
