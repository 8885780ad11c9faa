"""Simulation speed of the Dreamer model: `python benchmarks/sim_step.py [--scene slope8]`.

Prints MuJoCo steps/s and the realtime factor at the model's timestep, for
the physics alone (robot standing, zero torque) and for the joint-servo drive
up the ramp (physics plus the Python servo and contact bookkeeping).
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from models.drive_check import drive_over, load


def physics_only(scene: str, steps: int, repeats: int) -> np.ndarray:
    model, data = load(scene)
    per_step = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            mujoco.mj_step(model, data)
        per_step.append((time.perf_counter() - t0) / steps)
    return np.array(per_step)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="slope8")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()
    model, _ = load(args.scene)
    dt = model.opt.timestep
    per_step = physics_only(args.scene, args.steps, args.repeats)
    med, p99 = np.median(per_step), np.percentile(per_step, 99)
    print(f"scene {args.scene}, timestep {dt * 1e3:g} ms, nq {model.nq}, nv {model.nv}")
    print(f"physics only ({args.repeats} x {args.steps} steps): {1 / med:,.0f} steps/s median "
          f"(p99 block {p99 * 1e6:.1f} us/step), realtime factor {dt / med:.1f}")  # fmt: skip
    result = drive_over(args.scene, speed=0.35)
    print(f"servo drive over the ramp ({result.steps} steps): {result.steps / result.wall_time_s:,.0f} steps/s, "
          f"realtime factor {result.realtime_factor:.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
