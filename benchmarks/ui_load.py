"""What the web UI costs the control loop: `python benchmarks/ui_load.py [--link L] [--seconds S] [--rounds N]`.

The product's own processes: a RobotProcess (the Session, its paced 1 kHz loop at real-time
priority where the machine grants it, the simulation) and, in this process, viser with the
OperatorUI, as `workstation serve` composes them. Three phases, each after the whole-body law is
active and a fresh timing window is opened:

- alone: the loop with no UI server at all;
- watching: the UI serving one headless Chromium (Debian's) that shows the robot at 30 Hz and the
  plots at 10 Hz;
- dragging: that browser, in control, dragging the grip handle back and forth with the real mouse.

Each phase prints the deadlines missed (%), the control phase's (estimate + control) median and p99
(µs) and the realtime factor (simulated over wall-clock seconds). The rounds repeat the three phases
in turn (a 2-core VM runs in phases: compare within a round, then across rounds). The summary gives
each phase's median over the rounds, the UI's cost beside the issue's budget (+0.2 percentage points
of missed deadlines, +10 % control p99) and the floor: what the bare pacing of this machine loses
(`pacing_floor.py`, the same loop around a 300 µs spin).
"""

from __future__ import annotations

import argparse
import functools
import math
import statistics
import time
from pathlib import Path

import mujoco
import numpy as np
from pacing_floor import measure as pacing_floor  # benchmarks/ is on sys.path when this runs as a script

import models
from control_core.core import Stage
from control_core.loop import REALTIME_PRIORITY
from workstation.robot_process import RobotOptions, RobotProcess

ACTIVE = list(Stage).index(Stage.ACTIVE)
PHASES = ("alone", "watching", "dragging")
DRAG_PX = 40.0  # the mouse's swing along the handle's x arrow, either side
DRAG_PERIOD_S = 4.0


def _wait(robot: RobotProcess, condition, timeout_s: float, what: str):
    s = robot.status.wait(condition, timeout_s, poll_s=0.05)
    if s is None:
        raise SystemExit(f"ui_load: timed out waiting for {what}")
    return s


def _window(robot: RobotProcess, seconds: float, during=None) -> dict:
    """Open a timing window, run `during` (or sleep) for `seconds`, and read the window."""
    robot.call("timing", reset=True)
    s0, w0 = robot.status.read(), time.monotonic()
    if during is None:
        time.sleep(seconds)
    else:
        during(seconds)
    timing = robot.call("timing", reset=True)
    s1, w1 = robot.status.read(), time.monotonic()
    timing["realtime_factor"] = (s1.sim_time - s0.sim_time) / (w1 - w0)
    timing["tilt_deg"] = _tilt_deg(s1.qpos_true)
    return timing


def _tilt_deg(qpos: np.ndarray) -> float:
    qx, qy = qpos[4], qpos[5]
    return math.degrees(math.acos(max(-1.0, min(1.0, 1 - 2 * (qx * qx + qy * qy)))))


def _drag(op, seconds: float) -> None:
    """Hold the grip handle and swing it along its x arrow for `seconds`."""
    centre, direction = op.find_x_arrow()
    mouse = op.page.mouse
    mouse.move(*centre)
    mouse.down()
    start = time.monotonic()
    try:
        while (t := time.monotonic() - start) < seconds:
            mouse.move(*(centre + DRAG_PX * math.sin(2 * math.pi * t / DRAG_PERIOD_S) * direction))
            time.sleep(0.05)
    finally:
        mouse.move(*centre)
        mouse.up()


def _row(name: str, t: dict) -> str:
    return (
        f"{name:9s} missed {t['missed_pct']:6.3f} %  control median {1e6 * t['control_median_s']:6.1f} us"
        f"  p99 {1e6 * t['control_p99_s']:6.1f} us  realtime {t['realtime_factor']:5.3f}"
        f"  ticks {t['ticks']:6d}  tilt {t['tilt_deg']:.1f} deg"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--link", default="direct", help="direct (default) or sim (the CAN bridge)")
    parser.add_argument("--scene", default="slope8", choices=models.SCENE_NAMES)
    parser.add_argument("--seconds", type=float, default=20.0, help="each phase's window")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path("out/ui_load"))
    args = parser.parse_args()

    import viser

    from workstation.browser_driver import Operator, chromium, free_port
    from workstation.ui import OperatorUI

    floor = pacing_floor(300e-6, args.seconds, REALTIME_PRIORITY)
    print(
        f"floor: the bare 1 kHz pacing around a 300 us spin ({floor['scheduling']}) misses "
        f"{floor['missed_pct']:.3f} % over {args.seconds:g} s"
    )
    nq = mujoco.MjModel.from_xml_path(str(models.scene_path(args.scene))).nq
    robot = RobotProcess(RobotOptions(args.scene, args.link, args.out), nq)
    results: dict[str, list[dict]] = {p: [] for p in PHASES}
    try:
        print(f"link {robot.first_info.link} ({robot.first_info.path}), scene {args.scene}")
        robot.call("arm", group="upper body", on=True)
        robot.call("arm", group="base", on=True)
        _wait(robot, lambda s: s.stage == ACTIVE and s.base_enabled, 30, "the whole-body law active")
        with chromium() as browser:
            for round_ in range(args.rounds):
                results["alone"].append(_window(robot, args.seconds))
                server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
                ui = OperatorUI(robot, server, args.scene, token=None)
                op = Operator(browser, f"http://127.0.0.1:{server.get_port()}")
                try:
                    op.click("Take control")
                    op.wait_for_text("controlled by you")
                    op.set_checkbox("Follow base", False)  # the handle stays where the screenshot finds it
                    op.find_x_arrow()  # the scene is drawn
                    results["watching"].append(_window(robot, args.seconds))
                    results["dragging"].append(_window(robot, args.seconds, functools.partial(_drag, op)))
                finally:
                    op.close()
                    ui.close()
                    server.stop()
                print(f"round {round_ + 1}:")
                for phase in PHASES:
                    print("  " + _row(phase, results[phase][-1]))
                robot.call("reset_robot")
                robot.call("reset_fault")
                robot.call("arm", group="upper body", on=True)
                robot.call("arm", group="base", on=True)
                _wait(robot, lambda s: s.stage == ACTIVE and s.base_enabled, 30, "the whole-body law active again")
    finally:
        robot.close()

    def median(phase: str, key: str) -> float:
        return statistics.median(r[key] for r in results[phase])

    print(f"\nmedian over {args.rounds} rounds of {args.seconds:g} s (link {args.link}):")
    for phase in PHASES:
        print(
            f"  {phase:9s} missed {median(phase, 'missed_pct'):6.3f} %"
            f"  control median {1e6 * median(phase, 'control_median_s'):6.1f} us"
            f"  p99 {1e6 * median(phase, 'control_p99_s'):6.1f} us  realtime {median(phase, 'realtime_factor'):5.3f}"
        )
    alone_missed, alone_p99 = median("alone", "missed_pct"), median("alone", "control_p99_s")
    for phase in PHASES[1:]:
        added = median(phase, "missed_pct") - alone_missed
        ratio = median(phase, "control_p99_s") / alone_p99
        print(
            f"  UI {phase}: missed {added:+.3f} pp (budget +0.2), control p99 x{ratio:.3f} (budget x1.10)"
            f"{'' if added <= 0.2 and ratio <= 1.10 else '  OVER BUDGET'}"
        )
    print(f"  floor: bare pacing misses {floor['missed_pct']:.3f} %")


if __name__ == "__main__":
    main()
