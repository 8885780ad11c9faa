"""The control loop's process: a Session, its status in shared memory, its verbs over a pipe.

`workstation serve` runs the UI (viser) in its own process and the loop here: a browser's pose
updates hold the UI process's GIL for about a millisecond each, which in the loop's process cost
it 2-5 % of its deadlines. This process asks for real-time scheduling for the loop's thread and
logs whether it got it.

Requests are (verb, kwargs) pairs; only the verbs in VERBS are served, each a Session method. A
refused request (bad value, no link, a failed link) is answered with its message; nothing a
request carries reaches the loop's thread unvalidated, and none can end the loop. The pipe
closing (the UI process gone) or SIGTERM closes the session: drives disabled, link closed.

STOP has a path of its own (RobotProcess.stop_now): a counter in shared memory that the UI process
increments and the loop reads after every tick. No pipe, lock or command thread stands between a
click and the drives: a verb being served (a link switch takes seconds) cannot delay it.
"""

from __future__ import annotations

import contextlib
import ctypes
import inspect
import logging
import multiprocessing
import signal
import threading
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from control_core.errors import ControlError
from control_core.loop import REALTIME_PRIORITY, request_fifo
from control_core.tuning import Tuning
from hw_bridge.errors import BridgeError
from models.errors import ModelError
from workstation.errors import WorkstationError
from workstation.scenarios import LiveScenario
from workstation.session import Session
from workstation.status import StatusBox

log = logging.getLogger(__name__)

VERBS = frozenset(
    {
        "arm",
        "stop_all",
        "reset_fault",
        "set_values",
        "set_defaults",
        "set_hand_mode",
        "set_posture_mode",
        "set_hand_goal",
        "hold_grip",
        "release_grip",
        "switch_link",
        "set_scene",
        "reset_robot",
        "record",
        "run_scenario",
        "stop_scenario",
        "scenario_state",
        "info",
        "timing",
    }
)
# What a request can cause and its sender fix: the packages' error roots. Anything else is a bug: it ends the robot
# process (the session closes, every drive disabled) with its traceback.
USER_ERRORS = (WorkstationError, ControlError, BridgeError, ModelError)
REPLY_TIMEOUT_S = 15.0  # a link switch brings every CAN node up over SDO: seconds, not milliseconds
SHUTDOWN_S = 1.5


@dataclass(frozen=True)
class RobotOptions:
    """What the robot process starts with: scene, link, where scenario outputs and recordings go."""

    scene: str = "slope8"
    link: str = "direct"
    out: Path = Path("out")
    realtime: bool = True
    tuning: Tuning | None = None  # the control core's settings (None: the packaged ones), pickled to the process


@dataclass(frozen=True)
class Reply:
    """ok: the verb ran and returned value; else error says why, in words."""

    ok: bool
    value: Any = None
    error: str = ""


def robot_main(conn: Connection, status_name: str, nq: int, options: RobotOptions, stops: ctypes.c_uint64) -> None:
    """The robot process's body: serve requests until the pipe closes, "shutdown" or SIGTERM; STOP whenever
    the shared stop counter moves."""
    logging.basicConfig(level=logging.INFO, format="robot: %(message)s")
    for chatty in ("canopen", "can"):  # every SDO and NMT step of a bus start; their warnings still show
        logging.getLogger(chatty).setLevel(logging.WARNING)
    # Ctrl-C reaches the whole process group: the UI process decides when this one stops.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    box = StatusBox(nq, name=status_name)
    session = None
    try:
        priority = REALTIME_PRIORITY if options.realtime else None
        if priority is not None:
            # Every thread of this process shares the GIL with the loop's: this one serves the verbs, the bus
            # links run their heartbeat senders. At normal priority a browser on the same cores preempts one
            # of them while it holds the GIL, and the real-time loop waits out the browser's time slice (a
            # priority inversion; a drag sends a verb every 16-50 ms). Just below the loop they run their
            # few hundred microseconds through. Asked for before the Session exists, so every thread it
            # starts inherits it (Linux threads inherit their creator's policy); the loop asks for its own.
            log.info("the robot process's other threads: %s", request_fifo(priority - 1))
        session = Session(
            options.scene, options.link, status=box, priority=priority, out=options.out, tuning=options.tuning
        )
        session.add_after_tick(_stop_on_count(session, stops))
        session.start()
        conn.send(Reply(True, session.info()))
        log.info("control loop on %s: %s", session.info().path, session.loop.scheduling)
        _serve(conn, _Verbs(session, LiveScenario(session, options.out)), stop)
    except USER_ERRORS as exc:
        with contextlib.suppress(OSError):
            conn.send(Reply(False, error=str(exc)))
    finally:
        if session is not None:
            session.close()
        box.close()


def _stop_on_count(session: Session, stops: ctypes.c_uint64):
    """An after-tick hook that runs session.stop_all() when the stop counter has moved since it last looked
    (the next tick disables every drive)."""
    seen = stops.value

    def hook(_report) -> None:
        nonlocal seen
        count = stops.value  # one ctypes read a tick
        if count != seen:
            seen = count
            session.stop_all(client="STOP")

    return hook


class _Verbs:
    """Where each verb is served: the live scenario's three, else the Session's method."""

    def __init__(self, session: Session, live: LiveScenario) -> None:
        self.session, self.live = session, live

    def __getattr__(self, verb: str) -> Any:
        owner = self.live if verb in ("run_scenario", "stop_scenario", "scenario_state") else self.session
        return getattr(owner, verb)


def _serve(conn: Connection, session: _Verbs, stop: threading.Event) -> None:
    while not stop.is_set():
        try:
            if not conn.poll(0.1):
                continue
            verb, kwargs = conn.recv()
        except (EOFError, OSError):
            return  # the UI process is gone
        if verb == "shutdown":
            return
        conn.send(_call(session, verb, kwargs))


def _call(session: _Verbs, verb: str, kwargs: dict) -> Reply:
    if verb not in VERBS or not isinstance(kwargs, dict):
        return Reply(False, error=f"request {verb!r}: expected one of {', '.join(sorted(VERBS))}")
    method = getattr(session, verb)
    try:
        inspect.signature(method).bind(**kwargs)
    except TypeError as exc:  # wrong arguments for the verb
        return Reply(False, error=f"request {verb}: {exc}")
    try:
        return Reply(True, method(**kwargs))
    except USER_ERRORS as exc:
        return Reply(False, error=str(exc))


class RobotProcess:
    """The UI's handle on the robot process: start it, call its verbs (thread-safe), stop it."""

    def __init__(self, options: RobotOptions, nq: int) -> None:
        context = multiprocessing.get_context("spawn")
        self.status = StatusBox(nq, create=True)
        self._conn, child = context.Pipe()
        self._stops = context.RawValue(ctypes.c_uint64, 0)
        self._process = context.Process(
            target=robot_main,
            args=(child, self.status.name, nq, options, self._stops),
            name="dreamer-robot",
            daemon=True,
        )
        self._lock = threading.Lock()
        self._stop_lock = threading.Lock()  # the counter's increment is not atomic between this process's threads
        self._process.start()
        child.close()
        first = self._receive(timeout_s=60.0)  # the child imports pinocchio and MuJoCo and opens the link
        if not first.ok:
            self.close()
            raise WorkstationError(first.error)
        self.first_info = first.value

    def call(self, verb: str, **kwargs: Any) -> Any:
        """Run a Session verb in the robot process; a WorkstationError carries a refusal's message."""
        with self._lock:
            try:
                self._conn.send((verb, kwargs))
            except OSError as exc:
                raise WorkstationError(f"the robot process is gone ({exc})") from exc
            reply = self._receive(REPLY_TIMEOUT_S)
        if not reply.ok:
            raise WorkstationError(reply.error)
        return reply.value

    def stop_now(self) -> None:
        """STOP: every drive disabled at the loop's next tick, whatever verb is being served."""
        with self._stop_lock:
            self._stops.value += 1

    def _receive(self, timeout_s: float) -> Reply:
        try:
            if self._conn.poll(timeout_s):
                return self._conn.recv()
        except (EOFError, OSError):
            pass
        code = self._process.exitcode
        return Reply(False, error=f"the robot process did not answer (exit code {code})")

    @property
    def alive(self) -> bool:
        """Whether the robot process runs."""
        return self._process.is_alive()

    def close(self) -> None:
        """Ask the robot process to stop (drives disabled, link closed); end it if it does not."""
        with self._lock, contextlib.suppress(OSError):
            self._conn.send(("shutdown", {}))
        self._process.join(SHUTDOWN_S)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(1.0)
        self._conn.close()
        self.status.close()
