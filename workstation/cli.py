"""The `workstation` command line."""

from __future__ import annotations

import argparse
import logging
import math
import sys
import warnings
from pathlib import Path

import numpy as np

import models
from control_core.errors import ControlError
from control_core.tuning import load_tuning
from hw_bridge.errors import BridgeError
from models.drive_check import drive_over
from models.summary import format_summary, model_summary
from workstation.errors import WorkstationError

TUNING_HELP = "a TOML file of the control core's settings over control_core/controller.toml's (sections and keys)"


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


def _scenario(args: argparse.Namespace) -> int:
    from workstation.robot_link import LinkOptions
    from workstation.scenarios import run_scenario

    link = LinkOptions(direct=args.direct, topology=args.topology, record=args.record, in_one_process=True)
    results = run_scenario(args.name, speed=args.speed, out=args.out, link=link, tuning=load_tuning(args.tuning))
    for m in results:
        print(f"{m['scenario']}: wrote {m['output_dir']}")
        for key, value in m.items():
            if key not in ("phases", "scenario", "output_dir"):
                print(f"  {key:<32}{value}")
    return 1 if any(m["tipped"] for m in results) else 0


def _envelope(args: argparse.Namespace) -> int:
    from workstation.envelope import grid, matching, quick_grid, run_envelope

    cases = matching(quick_grid() if args.quick else grid(), args.match)
    rows = run_envelope(cases, args.out, tuning=load_tuning(args.tuning), starts=args.starts, jobs=args.jobs)
    return 1 if any(r.failed for r in rows) else 0


def _bus_load(args: argparse.Namespace) -> int:
    from hw_bridge.bus_load import bus_loads, check_bus_load, format_bus_loads
    from hw_bridge.topology import load_topology

    topology = load_topology(args.topology)  # a TopologyError (a BridgeError): main reports it, exit 2
    print(format_bus_loads(bus_loads(topology)))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_bus_load(topology)  # a BusLoadError (> 100 %) likewise
    for w in caught:
        print(f"workstation: warning: {w.message}", file=sys.stderr)
    return 0


def _simulate(args: argparse.Namespace) -> int:
    import contextlib
    import os
    import signal
    import time

    from control_core.loop import REALTIME_PRIORITY
    from hw_bridge.standin import world_for
    from hw_bridge.topology import load_topology
    from hw_bridge.world_box import PushBox, TruthBox
    from workstation.robot_link import standin_on
    from workstation.sim_process import PARENT_GONE_S, READY

    topology = load_topology(args.topology)
    world = world_for(topology, args.scene)
    after_cycle = None
    parent = None
    if args.truth:  # started by a workstation: its world's boxes (the workstation unlinks them)
        nq, nv = world.model.nq, world.model.nv
        truth, push = TruthBox(nq, nv, args.truth, track=False), PushBox(nq, nv, args.push, track=False)
        start = push.start()
        if start is not None:
            world.restore(start)
        parent = os.getppid()

        def after_cycle() -> None:
            force = push.hand_force()
            if force is not None:
                world.apply_hand_force(force)
            truth.write(world.truth())

    if args.start_x:
        world.place_base(args.start_x)
    if args.truth:
        truth.write(world.truth())
    # SIGTERM (the workstation stopping it) ends the run as Ctrl-C does. Started by a workstation, it leaves
    # Ctrl-C to that workstation (the whole terminal gets it), which disables the drives first, then stops it.
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    if parent is not None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    # The serving thread just below the control loop's priority: a simulated robot is hardware, not preempted by
    # the browser's process.
    priority = REALTIME_PRIORITY - 1
    with standin_on(topology, world, args.record, after_cycle=after_cycle, priority=priority) as standin:
        for bus in topology.buses:
            nodes = [f"{j.name}={j.node_id}" for j in topology.joints_on(bus.name)]
            if topology.imu.bus == bus.name:
                nodes.append(f"imu={topology.imu.node_id}")
            print(f"{bus.name:<10} {bus.interface}:{bus.channel}  {' '.join(nodes)}")
        print(f"{READY} on scene {args.scene}: one physics period per SYNC; Ctrl-C stops", flush=True)
        end = None if args.seconds is None else time.monotonic() + args.seconds
        gone_since = None
        with contextlib.suppress(KeyboardInterrupt):
            while end is None or time.monotonic() < end:
                time.sleep(0.05)
                if parent is not None and os.getppid() != parent:
                    gone_since = gone_since or time.monotonic()
                    if time.monotonic() - gone_since > PARENT_GONE_S:
                        print("the workstation that started this stand-in is gone: stopping", flush=True)
                        break
        print(f"stopped: {standin.stats()} (serving thread {standin.scheduling})", flush=True)
    return 0


def _serve(args: argparse.Namespace) -> int:
    from workstation.serve import ServeOptions, serve

    # The UI's events (a controlling browser gone, a drag ended for want of pongs) go to the console beside
    # the robot process's; viser's and the websocket libraries' INFO stay out.
    logging.basicConfig(level=logging.WARNING, format="ui: %(message)s")
    logging.getLogger("workstation").setLevel(logging.INFO)

    options = ServeOptions(
        host=args.host,
        port=args.port,
        token=args.token,
        scene=args.scene,
        link=args.link,
        out=args.out,
        realtime=not args.no_realtime,
        tuning=load_tuning(args.tuning),
    )
    return serve(options)


def build_parser() -> argparse.ArgumentParser:
    """The command line's parser: the subcommands serve, model, drive, scenario, envelope, simulate and bus-load, each
    with its handler as `run`."""
    parser = argparse.ArgumentParser(prog="workstation", description="Dreamer teleoperation workstation")
    sub = parser.add_subparsers(dest="command", required=True)
    serve = sub.add_parser("serve", help="the operator's web UI on the simulated (or real) robot, until Ctrl-C")
    serve.add_argument("--host", default="127.0.0.1", help="listen address (default 127.0.0.1; others need --token)")
    serve.add_argument("--port", type=int, default=8080, help="port (default 8080; a busy one becomes the next free)")
    serve.add_argument("--token", help="a secret a browser must give to take control (required off loopback)")
    serve.add_argument("--scene", choices=models.SCENE_NAMES, default="slope8", help="simulated scene (default slope8)")
    serve.add_argument(
        "--link",
        default="direct",
        help="direct (default), sim, vcan, real or a topology TOML file; switchable in the UI",
    )
    serve.add_argument("--out", type=Path, default=Path("out"), help="where recordings and scenario outputs go")
    serve.add_argument("--no-realtime", action="store_true", help="do not ask for SCHED_FIFO for the control loop")
    serve.add_argument("--tuning", type=Path, help=TUNING_HELP)
    serve.set_defaults(run=_serve)
    sub.add_parser("model", help="print the model: masses, joints and limits, sizes, scenes").set_defaults(run=_model)
    drive = sub.add_parser(
        "drive", help="drive the simulated base over a scene, upper body held by joint PD (a model check)"
    )
    drive.add_argument("--scene", choices=models.SCENE_NAMES, default="slope8")
    drive.add_argument("--speed", type=float, default=0.35, help="base speed, m/s (0 < speed <= 1)")
    drive.set_defaults(run=_drive)
    scenario = sub.add_parser("scenario", help="run a headless closed-loop scenario of the whole-body controller")
    scenario.add_argument("name", choices=("slope-guide", "slope-goal", "stand"))
    scenario.add_argument("--out", type=Path, default=Path("out"), help="output folder (default: out)")
    scenario.add_argument("--speed", type=float, default=0.35, help="lead speed along the ground, m/s (default 0.35)")
    scenario.add_argument(
        "--direct", action="store_true", help="reach the simulated robot without the CAN bridge (for comparison)"
    )
    scenario.add_argument("--topology", default="sim", help="bus topology: a preset (sim, vcan, real) or a TOML file")
    scenario.add_argument("--record", type=Path, help="write the bus traffic to FILE (candump format for .log)")
    scenario.add_argument("--tuning", type=Path, help=TUNING_HELP)
    scenario.set_defaults(run=_scenario)
    envelope = sub.add_parser(
        "envelope", help="run the controller's envelope grid headless and print a row a case against its targets"
    )
    envelope.add_argument("--quick", action="store_true", help="a few cases of each kind (a minute or two)")
    envelope.add_argument(
        "--match", action="append", default=[], metavar="TEXT",
        help="only the cases whose name contains TEXT (case-insensitive; repeat for more), e.g. 'slope8 guide'",
    )  # fmt: skip
    envelope.add_argument("--out", type=Path, help="write envelope.json into this folder")
    envelope.add_argument("--tuning", type=Path, help=TUNING_HELP)
    envelope.add_argument(
        "--starts", type=int, default=1, help="run each case from N starts 0.1 mm apart; its row is their worst"
    )
    envelope.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    envelope.set_defaults(run=_envelope)
    simulate = sub.add_parser(
        "simulate", help="run the MuJoCo stand-in drives on a topology's buses until stopped (Ctrl-C)"
    )
    simulate.add_argument("--topology", default="vcan", help="a preset (sim, vcan, real) or a TOML file")
    simulate.add_argument("--scene", choices=models.SCENE_NAMES, default="slope8")
    simulate.add_argument("--record", type=Path, help="write the bus traffic to FILE (candump format for .log)")
    simulate.add_argument("--seconds", type=float, help="stop after this many seconds (default: run until Ctrl-C)")
    simulate.add_argument("--start-x", type=float, default=0.0, help="the base's start, world x, m (default 0)")
    simulate.add_argument(
        "--truth", metavar="NAME", help="publish the ground truth to a workstation's shared memory NAME"
    )
    simulate.add_argument("--push", metavar="NAME", help="take hand force and start state from shared memory NAME")
    simulate.set_defaults(run=_simulate)
    bus_load = sub.add_parser("bus-load", help="print each CAN bus's worst-case load for a topology")
    bus_load.add_argument("topology", nargs="?", default="sim", help="a preset (sim, vcan, real) or a TOML file")
    bus_load.set_defaults(run=_bus_load)
    return parser


def main(argv: list[str] | None = None) -> int:
    """The `workstation` command on argv (None: sys.argv[1:]): the subcommand's exit status, or 2 with the message on
    stderr for an error of one of the packages' roots (argparse exits 2 on a bad argument)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "drive" and not 0 < args.speed <= 1.0:
        parser.error(f"--speed {args.speed}: expected 0 < speed <= 1 m/s")
    if args.command == "simulate" and args.seconds is not None and not args.seconds > 0:  # NaN too
        parser.error(f"--seconds {args.seconds}: expected a number of seconds > 0")
    if args.command == "simulate" and (args.truth is None) != (args.push is None):
        parser.error("--truth and --push: give both (a workstation's world boxes) or neither")
    if args.command == "simulate" and not math.isfinite(args.start_x):
        parser.error(f"--start-x {args.start_x}: expected a finite number of metres")
    # The packages' error roots are what a user can cause and fix; anything else is a bug, and its traceback shows.
    try:
        return args.run(args)
    except (models.ModelError, BridgeError, ControlError, WorkstationError) as exc:
        print(f"workstation: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
