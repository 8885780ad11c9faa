"""The `workstation` command line."""

from __future__ import annotations

import argparse
import sys

import numpy as np

import models
from models.drive_check import drive_over
from models.summary import format_summary, model_summary


def _model(_: argparse.Namespace) -> int:
    print(format_summary(model_summary()))
    return 0


def _drive(args: argparse.Namespace) -> int:
    r = drive_over(args.scene, speed=args.speed)
    print(f"scene {r.scene}: drove {r.end_x_m - r.start_x_m:.3f} m at {r.speed_mps} m/s in {r.sim_time_s:.2f} s")
    print(f"  longest wheel airtime (s): {np.array2string(r.max_wheel_airtime_s, precision=3)}")
    print(f"  largest tilt from the ground normal: {r.max_tilt_deg:.2f} deg; tipped: {r.tipped}")
    print(f"  realtime factor {r.realtime_factor:.2f} ({r.steps} steps in {r.wall_time_s:.2f} s)")
    return 1 if r.tipped else 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="workstation", description="Dreamer teleoperation workstation")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("model", help="print the model: masses, joints and limits, sizes, scenes").set_defaults(run=_model)
    drive = sub.add_parser(
        "drive", help="drive the simulated base over a scene, upper body held by joint PD (a model check)"
    )
    drive.add_argument("--scene", choices=models.SCENE_NAMES, default="slope8")
    drive.add_argument("--speed", type=float, default=0.35, help="base speed, m/s (0 < speed <= 1)")
    drive.set_defaults(run=_drive)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "drive" and not 0 < args.speed <= 1.0:
        parser.error(f"--speed {args.speed}: expected 0 < speed <= 1 m/s")
    try:
        return args.run(args)
    except models.ModelError as exc:
        print(f"workstation: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
