"""How far one scenario's metrics spread: `python benchmarks/scenario_spread.py [NAME] [--speed V] [--runs N]
[--tuning FILE]`.

Runs slope-guide (or slope-goal) N times without the bridge, the start shifted by
0.1 mm more each time, and prints every run's balance metrics and their
spread. Why: the closed loop over the ramp's edges (wheels hopping, torques
saturating) is chaotic; a change that only moves round-off (the odometry
translated by a constant) moved slope-guide's COM maximum at 0.7 m/s from
18.5 to 22.5 mm. One run cannot tell a better controller from a luckier one,
so compare the spreads of several. Two worker processes (these machines have
two cores); the figures do not depend on the machine's speed.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from control_core.tuning import load_tuning
from workstation.envelope import SHIFT_M
from workstation.robot_link import LinkOptions
from workstation.scenarios import metrics, slope_goal, slope_guide

KEYS = ("com_error_max_m", "com_error_rms_m", "min_wheel_normal_force_n", "heading_change_max_deg")


def one_run(args: tuple[str, float, float, str | None]) -> dict:
    name, speed, start_x, tuning = args
    scenario = slope_guide if name == "slope-guide" else slope_goal
    m = metrics(scenario(speed, LinkOptions(direct=True), start_x, load_tuning(tuning)), name)
    m["start_x"] = start_x
    return m


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("name", nargs="?", default="slope-guide", choices=("slope-guide", "slope-goal"))
    parser.add_argument("--speed", type=float, default=0.35)
    parser.add_argument("--runs", type=int, default=6)
    parser.add_argument("--tuning", help="the control core's settings over control_core/controller.toml's")
    args = parser.parse_args()
    jobs = [(args.name, args.speed, k * SHIFT_M, args.tuning) for k in range(args.runs)]
    with ProcessPoolExecutor(max_workers=2) as pool:
        runs = list(pool.map(one_run, jobs))
    print(f"{args.name} at {args.speed} m/s, {args.runs} runs, start shifted by {SHIFT_M * 1e3:.1f} mm each")
    for m in runs:
        cells = "  ".join(f"{k} {m[k]:.4g}" for k in KEYS)
        print(f"  start {m['start_x'] * 1e3:.1f} mm: {cells}  tipped {m['tipped']}")
    com = np.array([m["com_error_max_m"] for m in runs if not m["tipped"]]) * 1e3
    tipped = sum(m["tipped"] for m in runs)
    if len(com):
        print(
            f"COM error max over the runs that stood: median {np.median(com):.1f} mm, "
            f"range {com.min():.1f} to {com.max():.1f} mm; tipped {tipped} of {len(runs)}"
        )
    else:
        print(f"tipped {tipped} of {len(runs)}")


if __name__ == "__main__":
    main()
