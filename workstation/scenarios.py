"""Headless closed-loop scenarios: the paper's slope experiment and its companions.

Each scenario runs the control core unpaced against the simulated robot,
scripts the operator (enable flags, a gripping hand or a dragged goal), records
one row per control tick and writes metrics.json, trajectory.npz and
report.png. Ground truth (MuJoCo) is recorded for the metrics only; the
controller sees nothing but bus feedback.
"""

from __future__ import annotations

import json
import math
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

import models
from control_core.core import TickReport
from control_core.dynamics import RobotDynamics
from control_core.intent import FIELDS, HandMode
from control_core.tasks import ComTask, Gains
from control_core.tuning import Tuning
from models.state_conversion import StateMap
from workstation.errors import WorkstationError
from workstation.operator import Grip, GuidePath
from workstation.robot_link import BRIDGE, LinkOptions
from workstation.session import PERIOD_S, Session

Script = Iterator[None]  # a scripted operator: one step per control tick
UPPER_ON_S, BASE_ON_S, LEAD_S = 2.0, 3.0, 5.0
TRAVEL_M = 0.9  # along the slope
PAUSE_S = 1.5
SETTLE_S = 2.0
STAND_SETTLE_S = 3.0
MAX_TIME_S = 60.0
TIP_DEG = 25.0  # a base tilted further from the vertical has tipped (the ramp is 8 degrees)
SCENARIOS = ("slope-guide", "slope-goal", "stand")


class ScenarioError(WorkstationError, ValueError):
    """A scenario name or setting out of range."""


@dataclass
class Phase:
    """A named stretch of a run, in simulation time s: start_s, and end_s (NaN while it lasts)."""

    name: str
    start_s: float
    end_s: float = math.nan


class Recorder:
    """Rows of one run, one column per name, written into preallocated arrays (a row a control tick:
    a copy and a list append per value cost about three times an assignment)."""

    def __init__(self, capacity: int = 8192) -> None:
        self._columns: dict[str, np.ndarray] = {}
        self._capacity = capacity
        self._rows = 0

    def add(self, **values) -> None:
        """One row: every call gives the same names, each value the same shape (the first call's)."""
        row = self._rows
        if row == self._capacity:  # full: double every column
            self._capacity *= 2
            for k, column in self._columns.items():
                grown = np.empty((self._capacity, *column.shape[1:]), column.dtype)
                grown[:row] = column[:row]
                self._columns[k] = grown
        if not self._columns:
            for k, v in values.items():
                v = np.asarray(v)
                self._columns[k] = np.empty((self._capacity, *v.shape), v.dtype)
        columns = self._columns
        if values.keys() != columns.keys():  # a row left short would keep np.empty's garbage
            raise ValueError(f"recorder row {sorted(values)}: expected the names {sorted(columns)}")
        for k, v in values.items():
            columns[k][row] = v
        self._rows = row + 1

    @property
    def rows(self) -> int:
        """How many rows were added."""
        return self._rows

    def arrays(self) -> dict[str, np.ndarray]:
        """The rows so far, one array per name (views; rows once written never change)."""
        return {k: column[: self._rows] for k, column in self._columns.items()}


class ScenarioRun:
    """One scripted run on a Session: the script's operator, a row of records per tick, the phases.

    Headless (`play`), the run drives the session's loop unpaced, tick by tick. Live (`step`, from
    the session's after-tick hook in the paced loop), the loop drives the script.
    """

    def __init__(self, session: Session) -> None:
        self.session = session
        self.world = session.world
        self.terrain = models.terrain(session.scene)
        self.link = session.link
        self.backend = self.link.backend
        self.cm = session.cm
        self.intents = session.intents
        self.core = session.core
        self.loop = session.loop
        self.rec = Recorder()
        self.phases: list[Phase] = []
        self._truth = RobotDynamics(self.cm)
        self._truth_com = ComTask(np.zeros(2), Gains(0.0, 0.0))
        self._map = StateMap(self.world.model, self.cm.model)
        self.grip_force = np.zeros(3)
        self.grip_point = np.full(3, np.nan)
        # The world's truth after the last tick, read once a tick (in this process or the stand-in's).
        self.truth = self.world.truth()
        self._wall_start = time.perf_counter()
        self.start_monotonic = time.monotonic()  # the clock of the bridge's EMCY records
        self._start_time = self.truth.time_s

    @classmethod
    def headless(
        cls, scene: str, start_x: float = 0.0, link: LinkOptions = BRIDGE, tuning: Tuning | None = None
    ) -> ScenarioRun:
        """A run on its own unpaced session (closed with the run); tuning: the control core's (default: packaged)."""
        return cls(Session(scene, link, paced=False, start_x=start_x, tuning=tuning))

    def close(self) -> None:
        """Shut the robot link down (the bridge's buses and threads)."""
        self.session.close()

    def __enter__(self) -> ScenarioRun:
        return self

    def __exit__(self, *_exc) -> None:
        self.close()

    def realtime_factor(self) -> float:
        """Simulated time per wall-clock time of the whole run (control, physics and recording)."""
        return (self.truth.time_s - self._start_time) / (time.perf_counter() - self._wall_start)

    def phase(self, name: str) -> None:
        """Start the phase `name` at the simulation's time; the one before ends there."""
        t = self.truth.time_s
        if self.phases:
            self.phases[-1].end_s = t
        self.phases.append(Phase(name, t))

    def truth_com_error(self) -> np.ndarray:
        """The COM task's coordinate (2,) m at MuJoCo's ground-truth state: the COM's horizontal offset from the support
        centre, heading axes (its goal is zero)."""
        self._truth.update_positions(self._map.q_to_pin(self.truth.qpos))
        return self._truth_com.coordinate(self._truth)

    def base_travel(self) -> float:
        """Distance (m) along the ground from the ramp's foot to the base (0 before it)."""
        return self.terrain.arc_length(self.terrain.ramp_start_x, float(self.truth.qpos[0]))

    def tick(self) -> TickReport:
        """One tick of the loop, recorded (headless)."""
        report = self.loop.tick()
        self.record(report)
        return report

    def record(self, report: TickReport) -> None:
        """One row: the tick's report and the simulation's truth (read here, once a tick). A truth no newer than
        the last row's (the stand-in's process had not published the period yet) adds no row: the rows' times
        only ever grow."""
        last = self.truth.time_s
        w = self.truth = self.world.truth()
        if self.rec.rows and w.time_s <= last:
            return
        self.rec.add(
            time=w.time_s,
            qpos=w.qpos,
            q_est=report.q,
            v_est=report.v,
            tau=report.tau,
            saturated=report.saturated.any(),
            com_error=self.truth_com_error(),
            com_error_ctrl=report.com_error,
            hand_error=report.hand_error,
            posture_error=report.posture_error,
            hand=w.hand_position,
            grip=self.grip_point,
            grip_force=self.grip_force,
            hand_force=report.hand_force,
            normal_force=w.wheel_load,
            slip=w.wheel_slip,
            biart=w.biarticular_error,
            enable=report.enable,
        )

    def play(self, script: Script) -> ScenarioRun:
        """Headless: tick after each step of the script until it ends."""
        for _ in script:
            self.tick()
        return self

    def run_until(self, done: Callable[[], bool], each: Callable[[], None] | None = None) -> Script:
        """Script steps (one a tick) until done() or MAX_TIME_S; each() before every tick."""
        while not done() and self.truth.time_s < MAX_TIME_S:
            if each is not None:
                each()
            yield

    def wait(self, seconds: float, each: Callable[[], None] | None = None) -> Script:
        """Script steps for `seconds` of bus time."""
        end = self.truth.time_s + seconds - 1e-9
        yield from self.run_until(lambda: self.truth.time_s >= end, each)


# -- the scenarios ---------------------------------------------------------------
def power_up(run: ScenarioRun) -> Script:
    """The operator's enable sequence: upper body at UPPER_ON_S, base at BASE_ON_S, the lead from LEAD_S."""
    run.phase("disabled")
    yield from run.wait(UPPER_ON_S)
    run.intents.update(upper_body_enabled=True)
    run.phase("upper body on")
    yield from run.wait(BASE_ON_S - UPPER_ON_S)
    run.intents.update(base_enabled=True)
    run.phase("base on")
    yield from run.wait(LEAD_S - BASE_ON_S)


def operator(
    run: ScenarioRun, speed: float, mode: HandMode, angle: float = 0.0
) -> tuple[GuidePath, Callable[[], None]]:
    """A grip path starting at the hand (`angle` rad off world x), and the per-tick action of the operator on it.

    GUIDE: the grip spring pulls the hand; GOAL: the path point is the hand goal.
    """
    world = run.world
    hand = run.truth.hand_position
    # The operator keeps the grip at its height over the floor under the robot;
    # a dragged goal keeps its height over the floor under itself.
    lead = float(hand[0] - run.truth.qpos[0]) if mode is HandMode.GUIDE else 0.0
    path = GuidePath(run.terrain, hand, speed, lead=lead, angle=angle)
    grip = Grip()

    def operate() -> None:
        point, velocity = path.step(PERIOD_S)
        run.grip_point = point
        if mode is HandMode.GUIDE:
            run.grip_force = grip.force(point, velocity, run.truth.hand_position, run.truth.hand_velocity)
            world.apply_hand_force(run.grip_force)
        else:
            run.intents.update(hand_goal=point)

    return path, operate


def lead_script(run: ScenarioRun, speed: float, mode: HandMode, angle: float = 0.0) -> Script:
    """Lead the hand up the ramp (`angle` rad off its fall line) until the base travelled TRAVEL_M along it,
    pause, lead back."""
    path, operate = operator(run, speed, mode, angle)
    path.direction = 1
    run.phase("lead up")
    yield from run.run_until(lambda: run.base_travel() >= TRAVEL_M, operate)
    path.direction = 0
    run.phase("pause")
    yield from run.wait(PAUSE_S, operate)
    path.direction = -1
    run.phase("lead down")
    yield from run.run_until(lambda: path.x <= path.start[0], operate)
    path.direction = 0
    run.phase("settle")
    yield from run.wait(SETTLE_S, operate)
    run.phase("end")


def slope_guide_script(run: ScenarioRun, speed: float) -> Script:
    """The paper's slope experiment, led by the hand."""
    yield from power_up(run)
    yield from lead_script(run, speed, HandMode.GUIDE)


def slope_goal_script(run: ScenarioRun, speed: float) -> Script:
    """The slope experiment with the hand's goal dragged in the world."""
    run.intents.update(hand_mode=HandMode.GOAL)
    yield from power_up(run)
    yield from lead_script(run, speed, HandMode.GOAL)


def stand_script(run: ScenarioRun, seconds: float = 20.0) -> Script:
    """Enable both groups and stand."""
    run.intents.update(upper_body_enabled=True, base_enabled=True)
    run.phase("settle")  # enabling on the ramp leans the torso forward: the base shifts ~2 cm
    yield from run.wait(STAND_SETTLE_S)
    run.phase("stand")
    yield from run.wait(seconds)
    run.phase("end")


def slope_guide(
    speed: float, link: LinkOptions = BRIDGE, start_x: float = 0.0, tuning: Tuning | None = None
) -> ScenarioRun:
    """start_x: m, the base's start along world x (benchmarks/scenario_spread.py shifts it a little)."""
    with ScenarioRun.headless("slope8", start_x, link, tuning) as run:
        return run.play(slope_guide_script(run, speed))


def slope_goal(
    speed: float, link: LinkOptions = BRIDGE, start_x: float = 0.0, tuning: Tuning | None = None
) -> ScenarioRun:
    """The slope experiment with a dragged hand goal, headless on slope8; start_x: m, the base's start along world x."""
    with ScenarioRun.headless("slope8", start_x, link, tuning) as run:
        return run.play(slope_goal_script(run, speed))


def stand(
    scene: str, start_x: float, seconds: float = 20.0, link: LinkOptions = BRIDGE, tuning: Tuning | None = None
) -> ScenarioRun:
    """Stand on `scene` with both groups enabled for `seconds` after settling, headless; start_x: m, along world x."""
    with ScenarioRun.headless(scene, start_x, link, tuning) as run:
        return run.play(stand_script(run, seconds))


# -- metrics and outputs ------------------------------------------------------------
def phase_mask(t: np.ndarray, phases: list[Phase], names: tuple[str, ...]) -> np.ndarray:
    """Where the times t fall in any of the phases named `names` (the last one open until the run's end)."""
    mask = np.zeros(len(t), bool)
    for p in phases:
        if p.name in names:
            mask |= (t >= p.start_s) & (t < (p.end_s if not math.isnan(p.end_s) else np.inf))
    return mask


def metrics(run: ScenarioRun, name: str) -> dict:
    """The run's metrics for metrics.json: COM, hand and posture errors, base travel, speed and drift, wheel loads,
    slip, tilt, heading and loop timing (the errors over the led phases, or the stand phase where none was led); for
    slope-goal the hand goal's error at the phase ends, and over the bridge its incomplete cycles, EMCYs and faults."""
    a = run.rec.arrays()
    t = a["time"]
    phases = run.phases
    driven = phase_mask(t, phases, ("lead up", "pause", "lead down"))
    if not driven.any():
        driven = phase_mask(t, phases, ("stand",))
    base_on = t >= next((p.start_s for p in phases if p.name in ("base on", "stand")), 0.0)
    com = np.linalg.norm(a["com_error"], axis=1)
    # The arc length grows with x: the farthest point of the run is the travel.
    travel = run.terrain.arc_length(run.terrain.ramp_start_x, float(a["qpos"][:, 0].max()))
    dt = np.diff(t, prepend=t[0] - PERIOD_S)
    speed = np.linalg.norm(np.gradient(a["qpos"][:, 0:3], t, axis=0), axis=1)
    stats = run.loop.stats()
    hand_err = np.linalg.norm(np.nan_to_num(a["hand_error"]), axis=1)
    posture = a["posture_error"][-1]
    m = {
        "scenario": name,
        "path": run.link.path,
        "com_error_max_m": float(com[driven].max()),
        "com_error_rms_m": float(np.sqrt(np.mean(com[driven] ** 2))),
        "hand_error_max_m": float(hand_err[driven].max()),
        "posture_error_final": float(np.linalg.norm(np.nan_to_num(posture))),
        "base_travel_m": travel,
        "base_speed_mean_mps": float(np.sum(speed[driven] * dt[driven]) / max(np.sum(dt[driven]), 1e-9)),
        "min_wheel_normal_force_n": float(a["normal_force"][base_on].min()),
        "biart_error_max_rad": float(a["biart"].max()),
        "wheel_slip_rms_mps": float(np.sqrt(np.mean(a["slip"][base_on] ** 2))),
        "torque_saturation_ratio": float(np.mean(a["saturated"])),
        "deadline_miss_ratio": stats.miss_ratio,
        "realtime_factor": run.realtime_factor(),
        "base_drift_m": float(np.linalg.norm(a["qpos"][driven][-1, 0:2] - a["qpos"][driven][0, 0:2])),
        "heading_change_max_deg": heading_change_max_deg(a["qpos"][driven]),
        "max_tilt_deg": float(tilt_deg(a["qpos"]).max()),
        "model_path": str(run.world.scene_path),
        # The last phase is still open when the run ends: it ends there (JSON has no NaN).
        "phases": [asdict(p) | {"end_s": _phase_end(p, t)} for p in phases],
        "control_step_median_us": 1e6 * (stats.phases["estimate"].median_s + stats.phases["control"].median_s),
    }
    m["tipped"] = m["max_tilt_deg"] > TIP_DEG
    if run.link.master is not None:
        bus = run.link.master.stats()
        m["bridge_incomplete_cycles"] = bus.incomplete
        m["bridge_emcy"] = [f"{e.joint} 0x{e.code:04X} at {e.time_s - run.start_monotonic:.3f} s" for e in bus.emcy]
        m["bridge_faults"] = {j: int(c) for j, c in zip(run.link.master.names, bus.faults, strict=True) if c}
    if name == "slope-goal":
        m["hand_goal_error_at_phase_ends_m"] = hand_goal_errors_at_phase_ends(run)
    return m


def hand_goal_errors_at_phase_ends(run: ScenarioRun) -> list[float]:
    """Goal mode: the hand's distance (m) from its goal (the recorded grip point) at the end of each led phase."""
    a = run.rec.arrays()
    t = a["time"]
    ends = [p.end_s for p in run.phases if p.name in ("lead up", "pause", "lead down", "settle")]
    err = np.linalg.norm(a["hand"] - a["grip"], axis=1)
    return [float(err[np.searchsorted(t, e) - 1]) for e in ends]


def _phase_end(phase: Phase, t: np.ndarray) -> float:
    """When the phase ended (s): its end, or for the one still open, the run's last tick (or its start)."""
    return phase.end_s if not math.isnan(phase.end_s) else max(phase.start_s, float(t[-1]))


def tilt_deg(qpos: np.ndarray) -> np.ndarray:
    """Tilt (deg) of the base's z-axis from the vertical, per qpos row (MuJoCo truth, (..., nq)):
    cos(tilt) = 1 - 2 (qx^2 + qy^2)."""
    cos_tilt = 1 - 2 * np.sum(qpos[..., 4:6] ** 2, axis=-1)
    return np.degrees(np.arccos(np.clip(cos_tilt, -1.0, 1.0)))


def heading_change_max_deg(qpos: np.ndarray) -> float:
    """Largest turn (deg) of the base's heading (MuJoCo truth, qpos rows (k, nq)) from the first row's,
    unwrapped (a turn of 270 degrees reads 270)."""
    w, x, y, z = qpos[:, 3:7].T
    yaw = np.unwrap(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
    return float(np.degrees(np.abs(yaw - yaw[0])).max())


def write_outputs(run: ScenarioRun, m: dict, out: Path) -> None:
    """metrics.json (strict JSON), trajectory.npz (the recorded rows) and report.png into `out`."""
    out.mkdir(parents=True, exist_ok=True)
    # Strict JSON (a browser's JSON.parse refuses NaN): a non-finite metric is an error here, not a bad file.
    (out / "metrics.json").write_text(json.dumps(m, indent=2, allow_nan=False) + "\n")
    np.savez_compressed(out / "trajectory.npz", **run.rec.arrays())
    _report(run, m, out / "report.png")


def _report(run: ScenarioRun, m: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a = run.rec.arrays()
    t = a["time"]
    fig, axes = plt.subplots(5, 1, figsize=(9, 11), sharex=True)
    axes[0].plot(t, a["hand"][:, 0], label="hand x")
    axes[0].plot(t, a["hand"][:, 2], label="hand z")
    axes[0].plot(t, a["grip"][:, 0], "--", label="grip / goal x")
    axes[0].set_ylabel("hand (m)")
    axes[1].plot(t, 1e3 * a["com_error"][:, 0], label="x (heading)")
    axes[1].plot(t, 1e3 * a["com_error"][:, 1], label="y")
    axes[1].set_ylabel("COM error (mm)")
    axes[2].plot(t, np.linalg.norm(np.nan_to_num(a["posture_error"]), axis=1))
    axes[2].set_ylabel("posture error (rad)")
    axes[3].plot(t, a["qpos"][:, 0], label="base x")
    axes[3].plot(t, a["qpos"][:, 2], label="base z")
    axes[3].set_ylabel("base (m)")
    speed = np.linalg.norm(np.gradient(a["qpos"][:, 0:3], t, axis=0), axis=1)
    axes[4].plot(t, speed)
    axes[4].set_ylabel("base speed (m/s)")
    axes[4].set_xlabel("time (s)")
    colours = ["#eeeeee", "#e0ecf8", "#fdf0d5", "#e3f4e1", "#f6e1e1", "#ece1f6", "#f0f0f0"]
    for ax in axes:
        for i, p in enumerate(run.phases):
            ax.axvspan(p.start_s, _phase_end(p, t), color=colours[i % len(colours)], zorder=0)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper right", fontsize=8)
    # The phases' names on a top axis, slanted: inside the plot a 1 s phase's name ("upper body on") printed
    # over its neighbour's, and the legend hid the last ones.
    phase_axis = axes[0].secondary_xaxis("top")
    phase_axis.set_xticks([p.start_s for p in run.phases], [p.name for p in run.phases], fontsize=7)
    phase_axis.tick_params(axis="x", labelrotation=30)
    fig.suptitle(
        f"{m['scenario']}: COM error max {1e3 * m['com_error_max_m']:.1f} mm, "
        f"travel {m['base_travel_m']:.2f} m, min wheel load {m['min_wheel_normal_force_n']:.0f} N"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _labelled(link: LinkOptions, label: str) -> LinkOptions:
    """Two runs, two recordings: the run's label goes into the log's name."""
    if link.record is None:
        return link
    return replace(link, record=link.record.with_name(f"{link.record.stem}-{label}{link.record.suffix}"))


def check_writable(out: Path) -> None:
    """Create the output folder out, or a ScenarioError naming it and why it cannot be written."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as exc:
        raise ScenarioError(f"--out {out}: cannot write there ({exc.strerror or exc})") from exc


def run_scenario(
    name: str, speed: float = 0.35, out: Path | None = None, link: LinkOptions = BRIDGE, tuning: Tuning | None = None
) -> list[dict]:
    """Run a scenario through the CAN bridge (or, link.direct, without it); returns its metrics (two sets
    for `stand`) and writes outputs under out. tuning: the control core's (default: the packaged one)."""
    if name not in SCENARIOS:
        raise ScenarioError(f"scenario {name!r}: expected one of {', '.join(SCENARIOS)}")
    if not (0.05 <= speed <= 1.0):
        raise ScenarioError(f"--speed {speed}: expected 0.05 <= speed <= 1.0 m/s")
    if out is not None:
        check_writable(out)  # before the run, not after it (a slope run takes a minute)
    if name == "stand":
        terrain = models.terrain("slope8")
        mid = (terrain.ramp_start_x + terrain.ramp_end_x) / 2
        runs = [
            (label, stand(scene, x, link=_labelled(link, label), tuning=tuning))
            for label, scene, x in (("stand-flat", "flat", 0.0), ("stand-ramp", "slope8", mid))
        ]
    else:
        runs = [(name, (slope_guide if name == "slope-guide" else slope_goal)(speed, link, tuning=tuning))]
    results = []
    for label, run in runs:
        m = metrics(run, label)
        if out is not None:
            folder = out / label if name == "stand" else out
            m["output_dir"] = str(folder)
            write_outputs(run, m, folder)
        results.append(m)
    return results


class LiveScenario:
    """A scenario run live on a paced Session (the web UI's `Run`): the loop steps the script after each
    tick; the operator's grip or STOP ends it; at its end the metrics and files are written (in their own
    thread: report.png takes a second) under `out`/<scenario>-<time>.

    Only `guide` and `goal` slope runs and `stand` on the current scene are offered live; the headless
    `stand` scenario's two runs (flat and ramp) are one scene each here.
    """

    def __init__(self, session: Session, out: Path) -> None:
        self.session = session
        self.out = Path(out)
        self._run: ScenarioRun | None = None
        self._script: Script | None = None
        self._name = ""
        self._state = "no scenario run yet"
        self.output_dir = ""
        self._lock = threading.Lock()

    def run_scenario(self, name: str, speed: float = 0.35) -> None:
        """Start `name` from the scene's start (slope runs: slope8), the robot reset there."""
        if name not in SCENARIOS:
            raise ScenarioError(f"scenario {name!r}: expected one of {', '.join(SCENARIOS)}")
        if not (0.05 <= speed <= 1.0):
            raise ScenarioError(f"speed {speed}: expected 0.05 <= speed <= 1.0 m/s")
        session = self.session
        if session.world is None:
            raise ScenarioError("Run: scenarios need the simulated robot (Switch to direct or sim)")
        self.stop_scenario("replaced")
        session.remove_after_tick(self._step)
        scene = session.scene if name == "stand" else "slope8"
        session.reset_fault()
        session.set_values({spec.key: spec.default for spec in FIELDS})
        session.intents.update(hand_mode=HandMode.GUIDE, hand_goal=None, upper_body_enabled=False, base_enabled=False)
        if scene != session.scene:
            session.set_scene(scene)
        else:
            session.reset_robot()
        with self._lock:
            run = ScenarioRun(session)
            scripts = {
                "slope-guide": lambda: slope_guide_script(run, speed),
                "slope-goal": lambda: slope_goal_script(run, speed),
                "stand": lambda: stand_script(run),
            }
            self._run, self._script, self._name = run, scripts[name](), name
            self._state = f"{name}: running"
            self.output_dir = ""
        session.add_after_tick(self._step)

    def stop_scenario(self, why: str = "stopped") -> None:
        """End the running scenario where it is (its metrics are still written)."""
        with self._lock:
            if self._script is None:
                return
            self._script = None
        self._finish(why)

    def scenario_state(self) -> dict:
        """{"text": what the scenario is doing or what it measured, "output_dir": its files ("" until done)}."""
        run = self._run
        text = self._state
        if self._script is not None and run is not None and run.phases:
            text = f"{self._name}: {run.phases[-1].name}, t = {run.truth.time_s:.1f} s"
        return {"text": text, "output_dir": self.output_dir}

    def _step(self, report: TickReport) -> None:
        """After each tick, in the loop's thread: record it and let the script act for the next one."""
        script, run = self._script, self._run
        if script is None or run is None:
            return
        intent = self.session.intents.get()
        grip = self.session.grip
        if intent.estop or (grip is not None and grip.point is not None):
            self._script = None  # STOP, or the operator's hand takes over from the script
            self._finish("taken over by the operator" if not intent.estop else "ended by STOP")
            return
        run.record(report)
        try:
            next(script)
        except StopIteration:
            self._script = None
            self._finish("done")

    def _finish(self, why: str) -> None:
        run = self._run
        self.session.remove_after_tick(self._step)
        if run is None:
            return
        run.world.apply_hand_force(np.zeros(3))  # the script's grip lets go
        if not run.rec.arrays():
            self._state = f"{self._name}: {why} before its first tick"
            return
        self._state = f"{self._name}: {why}; writing metrics..."
        threading.Thread(target=self._write, args=(run, why), name="scenario-outputs", daemon=True).start()

    def _write(self, run: ScenarioRun, why: str) -> None:
        folder = self.out / f"{self._name}-{time.strftime('%Y%m%d-%H%M%S')}"
        try:
            if run.phases and run.phases[-1].name != "end":
                run.phase("end")
            m = metrics(run, self._name)
            m["ended"] = why
            write_outputs(run, m, folder)
        except (OSError, ValueError) as exc:
            self._state = f"{self._name}: {why}; metrics not written ({exc})"
            return
        self.output_dir = str(folder)
        self._state = (
            f"{self._name}: {why}. COM error max {1e3 * m['com_error_max_m']:.1f} mm, "
            f"least wheel load {m['min_wheel_normal_force_n']:.0f} N, travel {m['base_travel_m']:.2f} m, "
            f"tipped: {m['tipped']}; files in {folder}"
        )
