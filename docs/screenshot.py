"""The README's screenshot from a real run: `python docs/screenshot.py [--out docs/ui.png]`.

Starts `workstation serve` on slope8 as a user does, opens it in Debian's headless chromium, takes control,
enables both groups, leads the robot 0.3 m forward by a real mouse drag of the grip handle, and saves the
page once the robot stands balanced again.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from control_core.core import Stage
from workstation.browser_driver import Operator, chromium, serve

ACTIVE = list(Stage).index(Stage.ACTIVE)


def main() -> None:
    """Take the screenshot: serve, drive the UI in chromium as the module says, save the page to --out."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("ui.png"))
    args = parser.parse_args()
    served = serve()
    try:
        with chromium() as browser:
            op = Operator(browser, served.url)
            op.click("Take control")
            op.wait_for_text("controlled by you")
            op.set_checkbox("Enable upper body", True)
            op.set_checkbox("Enable base", True)
            served.wait(lambda s: s.stage == ACTIVE and s.base_enabled, 60, "the whole-body law active")
            op.set_checkbox("Follow base", False)  # the handle stays where the screenshot finds it
            hand0 = served.read().hand.copy()

            def ahead() -> float:
                g = served.read().grip_point
                return float(g[0] - hand0[0]) if np.isfinite(g[0]) else 0.0

            op.drag_x(ahead, 0.3, hold_s=2.0)
            op.set_checkbox("Follow base", True)
            time.sleep(5.0)  # the plots fill, the camera comes along
            # viser's notice that WebGL renders in software is this headless browser's, not the UI's
            for close in op.page.locator(".mantine-Notification-closeButton").all():
                close.click()
            time.sleep(0.5)
            op.screenshot(str(args.out))
            op.close()
        print(f"screenshot: {args.out}")
    finally:
        served.stop()


if __name__ == "__main__":
    main()
