"""`workstation serve`: the robot process and the web UI, until Ctrl-C or SIGTERM.

The UI binds 127.0.0.1 unless told otherwise; any other host needs a token, which a browser must
give to take control (watching needs none). Ctrl-C or SIGTERM disables the drives, closes the
link and ends both processes within about two seconds.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import mujoco

import models
from control_core.tuning import Tuning
from workstation.errors import WorkstationError
from workstation.robot_process import RobotOptions, RobotProcess

LOOPBACK = ("127.0.0.1", "localhost", "::1")


@dataclass(frozen=True)
class ServeOptions:
    """host, port: where viser listens; token: needed to take control when host is not loopback."""

    host: str = "127.0.0.1"
    port: int = 8080
    token: str | None = None
    scene: str = "slope8"
    link: str = "direct"
    out: Path = Path("out")
    realtime: bool = True
    tuning: Tuning | None = None  # the control core's settings (None: the packaged ones)

    def __post_init__(self) -> None:
        if self.host not in LOOPBACK and not self.token:
            raise WorkstationError(
                f"--host {self.host}: serving beyond this machine needs --token (a browser gives it to take control)"
            )
        if not 1 <= self.port <= 65535:
            raise WorkstationError(f"--port {self.port}: expected 1..65535")
        if self.scene not in models.SCENE_NAMES:
            raise WorkstationError(f"--scene {self.scene}: expected one of {', '.join(models.SCENE_NAMES)}")


def serve(options: ServeOptions, ready: threading.Event | None = None, stop: threading.Event | None = None) -> int:
    """Run until SIGINT/SIGTERM (or `stop` is set); 0 on a clean stop."""
    import viser  # after the checks: importing viser takes a second

    from workstation.ui import OperatorUI

    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    nq = mujoco.MjModel.from_xml_path(str(models.scene_path(options.scene))).nq
    robot = RobotProcess(RobotOptions(options.scene, options.link, options.out, options.realtime, options.tuning), nq)
    server = ui = None
    try:
        server = viser.ViserServer(host=options.host, port=options.port, verbose=False)
        ui = OperatorUI(robot, server, options.scene, options.token, options.tuning)
        url = f"http://{options.host}:{server.get_port()}"
        info = robot.first_info
        print(f"workstation: serving Dreamer on {url} (link {info.link}, scene {info.scene}); Ctrl-C stops", flush=True)
        print(f"workstation: status in shared memory {robot.status.name} ({robot.status.size} float64)", flush=True)
        if server.get_port() != options.port:
            print(f"workstation: port {options.port} was busy; using {server.get_port()}", flush=True)
        if ready is not None:
            ready.set()
        while not stop.wait(0.2):
            if not robot.alive:
                print("workstation: the robot process ended; stopping", file=sys.stderr)
                return 1
        return 0
    finally:
        started = time.monotonic()
        if ui is not None:
            ui.close()
        robot.close()  # drives disabled, link closed
        if server is not None:
            server.stop()
        print(f"workstation: stopped (drives disabled, link closed) in {time.monotonic() - started:.2f} s", flush=True)
