"""The one place that wires world, link, core and loop, and the operator's verbs on them.

`workstation serve`, the scenarios and the benchmarks all build a Session. Its verbs (start, close,
arm, stop_all, reset_fault, set_values, set_hand_mode, hold / release the grip, switch_link,
set_scene, reset_robot) are the same on every link: the bridge-less `direct` path, the CAN bridge
to the MuJoCo stand-in (`sim`, `vcan`) and the real buses (`real`, or a topology file), so callers
never branch on the link.

The loop publishes a status snapshot into a StatusBox every PUBLISH_EVERY ticks (about 60 Hz) and at the tick
an operator's change (a new intent) takes effect:
the UI reads it from another process and never blocks the loop. Verbs that change the structure
(the link, the scene) stop the loop first, disable every drive by closing the link, and leave the
robot disabled on no link if the new one fails to open.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import threading
import time
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import models
from control_core.backend import Backend
from control_core.core import ControlCore, Stage, TickReport
from control_core.intent import FIELDS, HandMode, IntentBox
from control_core.loop import ControlLoop
from control_core.posture import PostureMode
from control_core.tuning import Tuning, load_tuning
from hw_bridge.cia402 import State
from hw_bridge.errors import BridgeError
from hw_bridge.master import CanMaster, Group
from hw_bridge.recording import BusRecorder
from hw_bridge.sim_world import WorldTruth, WorldView
from hw_bridge.standin import is_simulated
from models.controller_model import ControllerModel, build_controller_model
from models.joints import ACTUATED_JOINTS
from workstation.errors import WorkstationError
from workstation.grip import HandGrip
from workstation.robot_link import LinkOptions, RobotLink, open_link, open_process_link, world_for_link
from workstation.status import GAIN_KEYS, StatusBox

log = logging.getLogger(__name__)

PERIOD_S = 1e-3
PUBLISH_EVERY = 16  # ticks: ~62 Hz at 1 kHz
LINKS = ("direct", "sim", "vcan", "real")  # or a topology TOML file
GROUPS = ("upper body", "base")
STAGES = tuple(Stage)
CONTROL_WINDOW = 1000  # ticks whose control time the status's median and p99 describe
STATS_EVERY = 32  # publishes between recomputing them (~0.5 s)


def link_options(choice: str | LinkOptions) -> LinkOptions:
    """The link for a choice: "direct", a topology preset ("sim", "vcan", "real") or a topology file."""
    if isinstance(choice, LinkOptions):
        return choice
    if not isinstance(choice, str) or not choice:
        raise WorkstationError(f"link {choice!r}: expected one of {', '.join(LINKS)} or a topology file")
    return LinkOptions(direct=True) if choice == "direct" else LinkOptions(topology=choice)


def link_name(options: LinkOptions) -> str:
    """How the status names a link: "direct", or the topology's name."""
    return "direct" if options.direct else options.bus_topology.name


@dataclass(frozen=True)
class SessionInfo:
    """What the status's numbers do not carry: the link (its name, path, whether it is simulated), the
    scene, the loop's scheduling, why the last link failed or the loop stopped, the grip's dead-man count."""

    link: str
    path: str
    simulated: bool
    scene: str
    scheduling: str
    error: str
    dead_man_releases: int
    drive_names: tuple[str, ...]


class Session:
    """World, link, core and loop for one operator, paced by the wall clock or unpaced (headless)."""

    def __init__(
        self,
        scene: str = "slope8",
        link: str | LinkOptions = "direct",
        *,
        paced: bool = True,
        start_x: float = 0.0,
        status: StatusBox | None = None,
        priority: int | None = None,
        out: Path = Path("out"),
        tuning: Tuning | None = None,
    ) -> None:
        if scene not in models.SCENE_NAMES:
            raise WorkstationError(f"scene {scene!r}: expected one of {', '.join(models.SCENE_NAMES)}")
        self.scene = scene
        self.start_x = start_x
        self.paced = paced
        self.priority = priority
        self.out = Path(out)  # recordings and live scenarios' outputs go here
        self.tuning = load_tuning() if tuning is None else tuning  # the control core's (control_core.tuning)
        self._recorder: BusRecorder | None = None
        self.cm: ControllerModel = build_controller_model()
        self.intents = IntentBox()
        self._carried: WorldTruth | None = None  # where the last link's world left the robot, for the next one
        self.grip: HandGrip | None = None
        self.link: RobotLink | None = None
        self.core: ControlCore | None = None
        self.loop: ControlLoop | None = None
        self.options: LinkOptions | None = None
        self.error = ""
        self._stack = ExitStack()
        self._lock = threading.RLock()  # serialises the structural verbs
        self._own_status = status is None
        self._status = status
        self._publish_count = 0
        self._published_seq = -1  # the intent's sequence number in the last snapshot
        self._window: collections.deque = collections.deque(maxlen=64)  # (wall, bus time, ticks, missed)
        self._control_stats = (0.0, 0.0)
        self._after_tick_hooks: tuple = ()  # replaced whole (copy on write): the loop iterates one tuple
        self._open(link)
        if self._status is None:
            nq = 0 if self.world is None else len(self.world.truth().qpos)
            self._status = StatusBox(nq, create=True)
        self._contact_offsets = self._wheel_contact_offsets()

    # -- life cycle --------------------------------------------------------------------------------
    def start(self) -> Session:
        """Run the loop in its own thread (paced by the wall clock, or unpaced)."""
        with self._lock:
            if self.loop is not None and self.loop._thread is None:
                self.loop.start(self.priority)
        return self

    def close(self) -> None:
        """Stop the loop, disable every drive and close the link; then the status box if it is ours."""
        with self._lock:
            self._stop_loop()
            self._close_link()
            if self._own_status and self._status is not None:
                self._status.close()
                self._status = None

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *_exc) -> None:
        self.close()

    @property
    def status_box(self) -> StatusBox:
        """Where the loop publishes its status."""
        assert self._status is not None, "the session is closed"
        return self._status

    @property
    def world(self) -> WorldView | None:
        """The open link's simulated world, in this process or the stand-in's (None: no link, a real robot, or a
        stand-in another process runs)."""
        return None if self.link is None else self.link.world

    @property
    def backend(self) -> Backend:
        """The link's backend (a WorkstationError when there is no link)."""
        return self._require_link().backend

    # -- the operator's verbs ----------------------------------------------------------------------
    def arm(self, group: str, on: bool, client: str = "") -> None:
        """Enable (on) or disable a drive group, "upper body" or "base"."""
        if group not in GROUPS:
            raise WorkstationError(f"drive group {group!r}: expected one of {', '.join(GROUPS)}")
        if on:
            self._require_link()
            if self.intents.get().estop:
                raise WorkstationError("STOP holds: Reset fault before enabling")
        field = "upper_body_enabled" if group == "upper body" else "base_enabled"
        self.intents.update(client, **{field: bool(on)})

    def stop_all(self, client: str = "") -> None:
        """STOP: every drive disabled at the next tick (brakes and dynamic braking hold), until reset_fault().

        A software stop: the drives' own safe torque off and a hardware e-stop are the safety functions."""
        self.intents.update(client, estop=True, upper_body_enabled=False, base_enabled=False)
        if self.grip is not None:
            self.grip.release()

    def reset_fault(self, client: str = "") -> None:
        """Clear STOP and the drives' latched faults (the groups stay disabled until enabled again)."""
        link = self.link
        if link is not None and link.master is not None:
            link.master.fault_reset(Group.ALL)
            link.master.enable(Group.ALL)
        self.intents.update(client, estop=False)

    def set_values(self, values: dict[str, float], client: str = "") -> None:
        """Set tunables by the intent's FIELDS keys (a ConfigError names a refused one; none is applied)."""
        self.intents.set_values(values, client)

    def set_defaults(self, client: str = "") -> None:
        """Every tunable back to its declared default."""
        self.intents.set_values({spec.key: spec.default for spec in FIELDS}, client)

    def set_hand_mode(self, mode: str, client: str = "") -> None:
        """ "guide" (led by the hand) or "goal" (the hand's goal dragged in the world)."""
        try:
            hand_mode = HandMode(mode)
        except ValueError:
            raise WorkstationError(f"hand mode {mode!r}: expected guide or goal") from None
        if self.grip is not None:
            self.grip.release()
        self.intents.update(client, hand_mode=hand_mode, hand_goal=None)

    def set_posture_mode(self, mode: str, client: str = "") -> None:
        """ "self_motion" (the paper's law) or "naive"."""
        try:
            posture = PostureMode(mode)
        except ValueError:
            raise WorkstationError(f"posture law {mode!r}: expected self_motion or naive") from None
        self.intents.update(client, posture_mode=posture)

    def set_hand_goal(self, goal: object, client: str = "") -> None:
        """Goal mode: the hand's goal in the world (3,) m (a ConfigError if not 3 finite numbers)."""
        if self.intents.get().hand_mode is not HandMode.GOAL:
            raise WorkstationError("hand goal: the hand mode is guide (switch to goal first)")
        self.intents.update(client, hand_goal=goal)

    def hold_grip(self, point: object) -> None:
        """Guide mode in simulation: the handle is at point (3,) m, world; its spring pulls the hand."""
        if self.grip is None:
            raise WorkstationError("grip: only a simulated robot has a simulated hand to pull (lead the real one)")
        self.grip.hold(point)

    def release_grip(self) -> None:
        """The handle let go: the pull ends."""
        if self.grip is not None:
            self.grip.release()

    def record(self, on: bool) -> str:
        """Start (on) or stop writing the bus traffic to a candump log under `out`; returns the file."""
        with self._lock:
            if not on:
                recorder, self._recorder = self._recorder, None
                if recorder is None:
                    return ""
                recorder.stop()
                return str(recorder.path)
            options = self.options
            if self.link is None or options is None or options.direct:
                raise WorkstationError("Record: the direct link has no bus to record (Switch to sim first)")
            if self._recorder is not None:
                return str(self._recorder.path)
            path = self.out / f"bus-{time.strftime('%Y%m%d-%H%M%S')}.log"
            self._recorder = BusRecorder(options.bus_topology, path).start()
            return str(path)

    def switch_link(self, choice: str | LinkOptions) -> None:
        """Disable the drives, close the link and open another; on failure the robot stays disabled on no
        link and a WorkstationError says why in words."""
        with self._lock:
            self._stop_loop()
            self._close_link()
            self._open(choice)
            self.start()

    def set_scene(self, scene: str) -> None:
        """Simulation only: the robot at the start of another scene (flat, slope8, slope12), disabled."""
        if scene not in models.SCENE_NAMES:
            raise WorkstationError(f"scene {scene!r}: expected one of {', '.join(models.SCENE_NAMES)}")
        with self._lock:
            self._require_simulated("Scene")
            self.scene = scene
            self.reset_robot()

    def reset_robot(self) -> None:
        """Simulation only: the robot back at the scene's start, at rest, disabled, on the same link."""
        with self._lock:
            options = self._require_simulated("Reset robot")
            self._stop_loop()
            self._close_link()
            self._carried = None
            self._open(options)
            self.start()

    def timing(self, reset: bool = False) -> dict:
        """The loop since the last reset (or since the link opened): ticks, missed deadlines and their
        percentage, and the control phase's (estimate + control) median and p99 in seconds; reset: start a
        new window after reading this one."""
        loop = self.loop
        if loop is None:
            raise WorkstationError("timing: no link, no loop")
        ticks, missed = loop.ticks - self._mark[0], loop.missed - self._mark[1]
        control = loop.recent_control_s(ticks)
        result = {
            "ticks": ticks,
            "missed": missed,
            "missed_pct": 100.0 * missed / max(ticks + missed, 1),
            "control_median_s": float(np.median(control)) if len(control) else float("nan"),
            "control_p99_s": float(np.percentile(control, 99)) if len(control) else float("nan"),
        }
        if reset:
            self._mark = (loop.ticks, loop.missed)
        return result

    def info(self) -> SessionInfo:
        """The link, scene and loop, in words."""
        loop = self.loop
        failure = "" if loop is None or loop.failure is None else f"control loop stopped: {loop.failure}"
        return SessionInfo(
            link="none" if self.options is None else link_name(self.options),
            path="no link" if self.link is None else self.link.path,
            simulated=self.world is not None,
            scene=self.scene,
            scheduling="" if loop is None else loop.scheduling,
            error=failure or self.error,
            dead_man_releases=0 if self.grip is None else self.grip.released_by_dead_man,
            drive_names=ACTUATED_JOINTS,
        )

    # -- opening and closing links -------------------------------------------------------------------
    def _open(self, choice: str | LinkOptions) -> None:
        """Open a link (and the simulated world it needs, from where the last link's left the robot); on failure,
        no link and a WorkstationError."""
        label = choice if isinstance(choice, str) else "link"
        self.intents.update(upper_body_enabled=False, base_enabled=False)
        try:
            options = link_options(choice)
            simulated = options.direct or is_simulated(options.bus_topology)
            if not simulated:
                self._carried = None
                link = self._stack.enter_context(open_real(options))
            elif options.standin_process:
                link = self._stack.enter_context(
                    open_process_link(options, self.scene, self._carried, self.start_x, self.paced)
                )
            else:
                world = world_for_link(self.scene, PERIOD_S, options)
                if self._carried is not None:
                    world.restore(self._carried)
                elif self.start_x:
                    world.place_base(self.start_x)
                link = self._stack.enter_context(open_link(world, options))
        except (BridgeError, models.ModelError, WorkstationError, OSError) as exc:
            self._stack.close()
            self.link, self.options, self.core, self.loop, self.grip = None, None, None, None, None
            self.error = f"{label}: {exc}"
            raise WorkstationError(self.error) from exc
        start = self._start_position(link.world)
        self.link, self.options, self.error = link, options, ""
        self.grip = None if self.world is None else HandGrip(self.world)
        self.core = ControlCore(self.cm, PERIOD_S, self.intents, start, self.tuning)
        self.loop = ControlLoop(link.backend, self.core, PERIOD_S, paced=self.paced, on_tick=self._after_tick)
        self._window.clear()
        self._mark = (0, 0)  # ticks, missed at the start of timing()'s window
        log.info("link %s open: %s", link_name(options), link.path)

    def _start_position(self, world: WorldView | None) -> np.ndarray:
        """The odometry's origin: where the last link's estimate left the base, else the world's start."""
        if self.core is not None:
            return self.core.estimator.position.copy()
        if world is not None:
            return world.truth().qpos[0:3].copy()
        return np.zeros(3)

    def _close_link(self) -> None:
        self.record(False)
        if self.grip is not None:
            self.grip.release()
            self.grip.apply()
        if self.world is not None:
            with contextlib.suppress(WorkstationError):  # a stand-in process that never served has left no state
                self._carried = self.world.truth()
        self._stack.close()  # the master's stop() disables every drive with its last cycles
        self.link, self.grip = None, None
        self._publish_closed()

    def _publish_closed(self) -> None:
        """The last snapshot, marked: no link, no drive enabled or commanded."""
        box = self._status
        if box is None:
            return
        for name in ("link_open", "tau", "enable", "saturated", "drive_state", "realtime_factor", "loop_rate"):
            box.view(name)[:] = 0.0
        box.publish()

    def _stop_loop(self) -> None:
        if self.loop is not None:
            self.loop.stop()

    def _require_link(self) -> RobotLink:
        if self.link is None:
            raise WorkstationError(f"no link ({self.error or 'closed'}): Switch to one first")
        return self.link

    def _require_simulated(self, verb: str) -> LinkOptions:
        if self.world is None or self.options is None:
            raise WorkstationError(f"{verb}: only in simulation (the link is {self.info().link})")
        return self.options

    def _wheel_contact_offsets(self) -> np.ndarray:
        """(3, 3): each wheel's contact point in the base frame (its centre one radius down the base z)."""
        model = self.cm.model
        return np.array([model.jointPlacements[w.joint_id].translation - [0, 0, w.radius] for w in self.cm.wheels])

    # -- each tick ----------------------------------------------------------------------------------
    def add_after_tick(self, hook) -> None:
        """Call hook(report) after each tick, in the loop's thread (a scripted operator)."""
        self._after_tick_hooks = (*self._after_tick_hooks, hook)

    def remove_after_tick(self, hook) -> None:
        """Stop calling hook."""
        self._after_tick_hooks = tuple(h for h in self._after_tick_hooks if h != hook)

    def _after_tick(self, report: TickReport) -> None:
        if self.grip is not None:
            self.grip.apply()
        for hook in self._after_tick_hooks:
            hook(report)
        self._publish_count += 1
        # Also at the tick an operator's change takes effect (a STOP shows at once, not up to 16 ms later).
        seq = self.core.intent.seq
        if (self._publish_count % PUBLISH_EVERY == 0 or seq != self._published_seq) and self._status is not None:
            self._published_seq = seq
            self._publish(report)

    def _publish(self, report: TickReport) -> None:
        """Fill and publish the status (every PUBLISH_EVERY ticks, in the loop's thread)."""
        box, core, loop, link = self._status, self.core, self.loop, self.link
        put = box.view
        now = time.perf_counter()
        self._window.append((now, report.time_s, loop.ticks, loop.missed))
        wall0, bus0, ticks0, missed0 = self._window[0]
        span = now - wall0
        put("link_open")[0] = 1.0
        put("ticks")[0], put("missed")[0], put("sim_time")[0] = loop.ticks, loop.missed, report.time_s
        if span > 0:
            put("realtime_factor")[0] = (report.time_s - bus0) / span
            put("loop_rate")[0] = (loop.ticks - ticks0) / span
            deadlines = (loop.ticks - ticks0) + (loop.missed - missed0)
            put("miss_recent")[0] = 100.0 * (loop.missed - missed0) / max(deadlines, 1)
        if (self._publish_count // PUBLISH_EVERY) % STATS_EVERY == 1:
            recent = loop.recent_control_s(CONTROL_WINDOW)
            if len(recent):
                self._control_stats = (float(np.median(recent)), float(np.percentile(recent, 99)))
        put("control_median")[0], put("control_p99")[0] = self._control_stats
        intent = core.intent
        put("stage")[0] = STAGES.index(core.stage)
        put("hand_mode")[0] = intent.hand_mode is HandMode.GOAL
        put("posture_mode")[0] = intent.posture_mode is PostureMode.NAIVE
        put("parked")[0], put("estop")[0] = core.parked, intent.estop
        put("upper_body_enabled")[0], put("base_enabled")[0] = intent.upper_body_enabled, intent.base_enabled
        put("intent_seq")[0] = intent.seq
        put("q")[:], put("v")[:] = report.q, report.v
        dyn = core.dyn
        rotation, position = dyn.base_rotation(), dyn.base_position()
        hand_task = core.guide if intent.hand_mode is HandMode.GUIDE else core.world_hand
        put("com_goal")[:] = core.com.goal
        put("hand_goal")[:] = hand_task.goal
        goal = hand_task.goal
        put("hand_goal_world")[:] = position + rotation @ goal if hand_task is core.guide else goal
        put("hand")[:] = dyn.frame_position(self.cm.hand_frame)
        put("com")[:] = dyn.com()
        put("contacts")[:] = (position + self._contact_offsets @ rotation.T).ravel()
        gains = core.effective_gains()
        put("gains")[:] = [gains[k] for k in GAIN_KEYS]
        put("com_error")[:] = np.nan_to_num(report.com_error)
        put("hand_error")[:] = np.nan_to_num(report.hand_error)
        put("posture_error")[0] = float(np.linalg.norm(np.nan_to_num(report.posture_error)))
        put("wheel_load")[:] = core.controller.normal_forces(report.tau) if report.valid else np.nan
        put("support_scale")[0] = core.controller.support_scale
        put("tau")[:], put("saturated")[:], put("enable")[:] = report.tau, report.saturated, report.enable
        put("hand_force")[:] = report.hand_force
        if link.master is not None:
            put("drive_state")[:] = [s.value for s in link.master.drive_states()]
            put("drive_fault")[:] = link.master.faults()
        else:
            enabled = link.backend.read().enabled
            put("drive_state")[:] = np.where(enabled, State.OPERATION_ENABLED.value, State.SWITCH_ON_DISABLED.value)
            put("drive_fault")[:] = 0.0
        world = self.world
        if world is not None:
            truth = world.truth()
            put("qpos_true")[:] = truth.qpos
            put("has_truth")[0] = 1.0
            put("wheel_load_true")[:] = truth.wheel_load
            grip = self.grip
            point = None if grip is None else grip.point
            put("grip_force")[:] = 0.0 if grip is None else grip.force
            put("grip_point")[:] = np.nan if point is None else point
        else:
            put("has_truth")[0] = 0.0
            put("wheel_load_true")[:] = np.nan
            put("grip_force")[:] = 0.0
            put("grip_point")[:] = np.nan
        box.publish()


@contextlib.contextmanager
def open_real(options: LinkOptions):
    """The CiA 402 master on real buses (no stand-in, no simulated world)."""
    with CanMaster(options.bus_topology) as master:
        master.enable(Group.ALL)
        yield RobotLink(master, f"bridge ({options.bus_topology.name} topology)", master)
