"""The controller's operating envelope: a grid of headless runs around the paper's one course.

`workstation envelope [--quick] [--match TEXT] [--out DIR]` runs every case of `grid()` (or of `quick_grid()`,
or those whose name contains a --match text),
prints one row a case and a summary against the targets, and writes envelope.json. Each case
runs headless through the CAN bridge in one process, as `workstation scenario` does (deterministic:
a case gives the same row on any machine).

The cases:
- lead: led up a ramp and back (the slope experiment) by the hand (guide) or by a dragged goal,
  on slope8 and slope12, at 0.25, 0.45 and 0.6 m/s, the front wheel 0.6, 1.0 or 1.8 m before the
  ramp's foot, along the fall line or 15 degrees off it;
- pull: standing on the flat or parked on the ramp, a 20 N or 60 N push on the hand for 0.5 s in
  four directions, then 4 s to recover;
- flat: a 3 m lead across the flat, then a stop.

Columns: COM error max and rms (ground truth, over the led or pushed phases), the least wheel load
and the time any wheel carried 0 N (from the base's enable on), the heading's largest turn from its
start, the hand's error at the phase ends (goal mode), the base's travel and its speed at the end,
tipped, realtime factor. TARGETS says what each case must meet.
"""

from __future__ import annotations

import contextlib
import json
import math
import multiprocessing
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

import models
from control_core.intent import HandMode
from control_core.tuning import Tuning, load_tuning
from workstation.errors import WorkstationError
from workstation.robot_link import BRIDGE
from workstation.scenarios import (
    PERIOD_S,
    STAND_SETTLE_S,
    TIP_DEG,
    ScenarioError,
    ScenarioRun,
    Script,
    check_writable,
    hand_goal_errors_at_phase_ends,
    heading_change_max_deg,
    lead_script,
    operator,
    phase_mask,
    power_up,
    tilt_deg,
)

DEFAULT_FRONT_M = 1.0  # the scripted course's front wheel before the ramp's foot (base at world x = 0)
PULL_S, RECOVER_S = 0.5, 4.0
FLAT_LEAD_M, FLAT_STOP_S = 3.0, 3.0
REST_SPEED = 0.02  # m/s: a base slower than this over the last 0.5 s has come to rest
PARK_ON_RAMP_M = 0.5  # m up the ramp from its foot, where the pulls on the ramp stand


@dataclass(frozen=True)
class Case:
    """One run of the grid. kind: "lead", "pull" or "flat"; scene; mode: who leads; speed: m/s along the
    ground; front_m: the front wheel's start before the ramp's foot, m; angle_deg: the lead's angle off the
    fall line; force_n and direction_deg: the pull (world xy); on_ramp: the pull parked on the ramp."""

    kind: str
    scene: str
    mode: HandMode = HandMode.GUIDE
    speed: float = 0.45
    front_m: float = DEFAULT_FRONT_M
    angle_deg: float = 0.0
    force_n: float = 0.0
    direction_deg: float = 0.0
    on_ramp: bool = False

    @property
    def name(self) -> str:
        """A short label: what, where, how."""
        if self.kind == "lead":
            angle = f" {self.angle_deg:g}deg" if self.angle_deg else ""
            return f"lead {self.scene} {self.mode.value} {self.speed:g} m/s from {self.front_m:g} m{angle}"
        if self.kind == "pull":
            where = "ramp" if self.on_ramp else "flat"
            return f"pull {where} {self.force_n:g} N at {self.direction_deg:g} deg"
        return f"flat lead {FLAT_LEAD_M:g} m {self.mode.value} {self.speed:g} m/s, stop"


def grid() -> tuple[Case, ...]:
    """Every case of the envelope."""
    cases = [
        Case("lead", scene, mode, speed, front)
        for scene in ("slope8", "slope12")
        for mode in (HandMode.GUIDE, HandMode.GOAL)
        for speed in (0.25, 0.45, 0.6)
        for front in (0.6, 1.0, 1.8)
    ]
    cases += [Case("lead", scene, mode, 0.45, angle_deg=15.0) for scene in ("slope8", "slope12") for mode in HandMode]
    cases += [
        Case("pull", "slope8" if on_ramp else "flat", force_n=force, direction_deg=direction, on_ramp=on_ramp)
        for on_ramp in (False, True)
        for force in (20.0, 60.0)
        for direction in (0.0, 90.0, 180.0, 270.0)
    ]
    cases.append(Case("flat", "flat"))
    return tuple(cases)


def matching(cases: tuple[Case, ...], texts: list[str]) -> tuple[Case, ...]:
    """The cases whose name contains any of texts (case-insensitive), in grid order; every case for no texts.
    A text that names no case is a WorkstationError: a typo would otherwise run nothing, or less than asked."""
    if not texts:
        return cases
    names = [case.name.lower() for case in cases]
    for text in texts:
        if not any(text.lower() in name for name in names):
            raise WorkstationError(f"envelope --match {text!r} names no case (e.g. {cases[0].name!r})")
    return tuple(case for case, name in zip(cases, names, strict=True) if any(t.lower() in name for t in texts))


def quick_grid() -> tuple[Case, ...]:
    """A few cases of each kind, for a first look (a minute or two)."""
    return (
        Case("lead", "slope8", HandMode.GUIDE, 0.45, 0.6),
        Case("lead", "slope12", HandMode.GOAL, 0.45, 1.8),
        Case("lead", "slope8", HandMode.GUIDE, 0.6),
        Case("lead", "slope12", HandMode.GUIDE, 0.45, angle_deg=15.0),
        Case("pull", "slope8", force_n=60.0, direction_deg=180.0, on_ramp=True),
        Case("flat", "flat"),
    )


@dataclass
class Row:
    """One case's measurements (mm, N, ms, deg, cm, m, m/s) and what it failed of TARGETS."""

    case: str
    com_max_mm: float
    com_rms_mm: float
    least_load_n: float
    zero_load_ms: float
    heading_max_deg: float
    hand_end_cm: float  # goal mode: the largest hand error at the end of a phase; NaN otherwise
    travel_m: float
    end_speed_mps: float
    tipped: bool
    realtime_factor: float
    failed: list[str] = field(default_factory=list)
    starts: int = 1  # the runs this row is the worst of (the start shifted SHIFT_M apart)
    com_max_best_mm: float = math.nan  # the smallest COM error max over those runs


def worst_of(rows: list[Row], case: Case) -> Row:
    """One row for runs of the same case from shifted starts: each measurement at its worst over them (the
    realtime factor their median), the failures of that worst row, the best COM error max beside it."""
    worst = Row(
        case=rows[0].case,
        com_max_mm=max(r.com_max_mm for r in rows),
        com_rms_mm=max(r.com_rms_mm for r in rows),
        least_load_n=min(r.least_load_n for r in rows),
        zero_load_ms=max(r.zero_load_ms for r in rows),
        heading_max_deg=max(r.heading_max_deg for r in rows),
        hand_end_cm=max(r.hand_end_cm for r in rows),
        travel_m=min(r.travel_m for r in rows),
        end_speed_mps=max(r.end_speed_mps for r in rows),
        tipped=any(r.tipped for r in rows),
        realtime_factor=float(np.median([r.realtime_factor for r in rows])),
        starts=len(rows),
        com_max_best_mm=min(r.com_max_mm for r in rows),
    )
    worst.failed = targets(case, worst)
    return worst


def targets(case: Case, row: Row) -> list[str]:
    """What the row fails of the envelope's targets (none: it holds)."""
    failed = ["tipped"] if row.tipped else []
    if case.kind == "lead" and case.speed <= 0.45:
        if row.least_load_n <= 0:
            failed.append(f"a wheel unloaded ({row.zero_load_ms:.0f} ms)")
        limit = 5.0 if case.scene == "slope8" else 6.0
        if row.com_max_mm > limit:
            failed.append(f"COM {row.com_max_mm:.1f} mm > {limit:g}")
        if case.mode is HandMode.GOAL and not row.hand_end_cm <= 2.0:
            failed.append(f"hand {row.hand_end_cm:.1f} cm > 2")
    elif case.kind == "lead":
        if row.com_max_mm > 10.0:
            failed.append(f"COM {row.com_max_mm:.1f} mm > 10")
        if row.zero_load_ms > 20.0:
            failed.append(f"a wheel unloaded {row.zero_load_ms:.0f} ms > 20")
    elif case.kind == "flat" and row.heading_max_deg > 0.5:
        failed.append(f"heading {row.heading_max_deg:.2f} deg > 0.5")
    elif case.kind == "pull" and row.end_speed_mps > REST_SPEED:
        failed.append(f"not at rest ({row.end_speed_mps:.3f} m/s)")
    return failed


def start_x(case: Case) -> float:
    """The base's world x at the start: the front wheel front_m before the ramp's foot, or up the ramp."""
    if case.kind == "pull" and case.on_ramp:
        return models.terrain(case.scene).ramp_start_x + PARK_ON_RAMP_M
    return DEFAULT_FRONT_M - case.front_m if case.kind == "lead" else 0.0


def script(run: ScenarioRun, case: Case) -> Script:
    """The case's operator."""
    if case.mode is HandMode.GOAL:
        run.intents.update(hand_mode=HandMode.GOAL)
    if case.kind == "lead":
        yield from power_up(run)
        yield from lead_script(run, case.speed, case.mode, math.radians(case.angle_deg))
    elif case.kind == "pull":
        yield from _pull(run, case)
    else:
        yield from _flat_lead(run, case)


def _pull(run: ScenarioRun, case: Case) -> Iterator[None]:
    run.intents.update(upper_body_enabled=True, base_enabled=True)
    run.phase("base on")
    yield from run.wait(STAND_SETTLE_S)
    a = math.radians(case.direction_deg)
    force = case.force_n * np.array([math.cos(a), math.sin(a), 0.0])
    run.phase("pull")
    run.world.apply_hand_force(force)
    run.grip_force = force
    yield from run.wait(PULL_S)
    run.world.apply_hand_force(np.zeros(3))
    run.grip_force = np.zeros(3)
    run.phase("recover")
    yield from run.wait(RECOVER_S)
    run.phase("end")


def _flat_lead(run: ScenarioRun, case: Case) -> Iterator[None]:
    yield from power_up(run)
    path, operate = operator(run, case.speed, case.mode)
    x0 = float(run.truth.qpos[0])
    path.direction = 1
    run.phase("lead up")
    yield from run.run_until(lambda: float(run.truth.qpos[0]) - x0 >= FLAT_LEAD_M, operate)
    path.direction = 0
    run.phase("pause")
    yield from run.wait(FLAT_STOP_S, operate)
    run.phase("end")


MEASURED = {"lead": ("lead up", "pause", "lead down"), "pull": ("pull", "recover"), "flat": ("lead up", "pause")}


def measure(run: ScenarioRun, case: Case) -> Row:
    """The case's row from the run's records."""
    a = run.rec.arrays()
    t = a["time"]
    measured = phase_mask(t, run.phases, MEASURED[case.kind])
    base_on = t >= next(p.start_s for p in run.phases if p.name == "base on")
    com = np.linalg.norm(a["com_error"], axis=1)[measured]
    loads = a["normal_force"][base_on].min(axis=1)
    hand_end = max(hand_goal_errors_at_phase_ends(run), default=math.nan)
    last = t >= t[-1] - 0.5
    speed = np.linalg.norm(np.gradient(a["qpos"][:, 0:2], t, axis=0), axis=1)
    row = Row(
        case=case.name,
        com_max_mm=1e3 * float(com.max()),
        com_rms_mm=1e3 * float(np.sqrt(np.mean(com**2))),
        least_load_n=float(loads.min()),
        zero_load_ms=1e3 * PERIOD_S * int(np.count_nonzero(loads <= 0.0)),
        heading_max_deg=heading_change_max_deg(a["qpos"]),
        hand_end_cm=100 * hand_end if case.mode is HandMode.GOAL else math.nan,
        travel_m=float(np.linalg.norm(a["qpos"][:, 0:2] - a["qpos"][0, 0:2], axis=1).max()),
        end_speed_mps=float(speed[last].mean()),
        tipped=bool(tilt_deg(a["qpos"]).max() > TIP_DEG),
        realtime_factor=run.realtime_factor(),
    )
    row.failed = targets(case, row)
    return row


SHIFT_M = 1e-4  # m between the starts of one case's runs (--starts): the loop over the ramp's edges is chaotic


def run_case(case: Case, tuning: Tuning | None = None, shift_m: float = 0.0) -> Row:
    """One case, headless through the bridge in one process, the start shift_m further along world x; tuning:
    the control core's (default: packaged)."""
    with ScenarioRun.headless(case.scene, start_x(case) + shift_m, BRIDGE, tuning) as run:
        run.play(script(run, case))
        return measure(run, case)


HEADER = (
    f"{'case':<44} {'COM max':>7} {'rms':>5} {'least':>6} {'0 N':>5} {'head':>5} {'hand':>5} "
    f"{'travel':>6} {'end v':>6} {'RT':>4}  verdict"
)


def format_row(row: Row) -> str:
    """One printed line: mm, mm, N, ms, deg, cm, m, m/s, realtime factor, what failed."""
    hand = "" if math.isnan(row.hand_end_cm) else f"{row.hand_end_cm:.1f}"
    verdict = "ok" if not row.failed else "FAIL: " + "; ".join(row.failed)
    spread = (
        f" (COM max {row.com_max_best_mm:.2f}-{row.com_max_mm:.2f} over {row.starts} starts)" if row.starts > 1 else ""
    )
    return (
        f"{row.case:<44} {row.com_max_mm:7.2f} {row.com_rms_mm:5.2f} {row.least_load_n:6.1f} "
        f"{row.zero_load_ms:5.0f} {row.heading_max_deg:5.2f} {hand:>5} {row.travel_m:6.2f} "
        f"{row.end_speed_mps:6.3f} {row.realtime_factor:4.1f}  {verdict}{spread}"
    )


def _run(job: tuple[Case, Tuning, float]) -> Row:
    return run_case(*job)


def run_envelope(
    cases: tuple[Case, ...],
    out: Path | None = None,
    echo=print,
    tuning: Tuning | None = None,
    starts: int = 1,
    jobs: int = 1,
) -> list[Row]:
    """Run the cases, echo a row each and the summary; write envelope.json under out if given (with the tuning
    the cases ran). starts: runs a case from starts SHIFT_M apart, its row their worst; jobs: worker processes."""
    if out is not None:
        check_writable(out)
    if not (1 <= starts <= 20 and 1 <= jobs <= 16):
        raise ScenarioError(f"--starts {starts}, --jobs {jobs}: expected 1..20 starts and 1..16 jobs")
    tuning = load_tuning() if tuning is None else tuning
    echo(f"tuning: {tuning.source}; {starts} start(s) a case, {SHIFT_M * 1e3:g} mm apart; {jobs} job(s)")
    echo("COM in mm, least wheel load in N, time at 0 N in ms, heading turn in deg, hand at phase ends in cm")
    echo(HEADER)
    rows, start = [], time.perf_counter()
    runs = [(case, tuning, k * SHIFT_M) for case in cases for k in range(starts)]
    with multiprocessing.get_context("fork").Pool(jobs) if jobs > 1 else contextlib.nullcontext() as pool:
        results = pool.imap(_run, runs) if pool is not None else map(_run, runs)
        for case in cases:
            row = worst_of([next(results) for _ in range(starts)], case) if starts > 1 else next(results)
            rows.append(row)
            echo(format_row(row))
    failed = [r for r in rows if r.failed]
    echo(f"{len(rows) - len(failed)} of {len(rows)} cases hold the targets ({time.perf_counter() - start:.0f} s)")
    for r in failed:
        echo(f"  {r.case}: {'; '.join(r.failed)}")
    if out is not None:
        document = {
            "cases": [asdict(c) | {"mode": c.mode.value} for c in cases],
            "rows": [{k: _finite_or_none(v) for k, v in asdict(r).items()} for r in rows],
            "tuning": {"source": tuning.source} | {f"{e.section}.{e.key}": e.value for e in tuning.entries},
        }
        (out / "envelope.json").write_text(json.dumps(document, indent=2, allow_nan=False) + "\n")
        echo(f"wrote {out / 'envelope.json'}")
    return rows


def _finite_or_none(value: object) -> object:
    """Strict JSON has no NaN: a measurement a case has not (a guided case's hand error) is null."""
    return None if isinstance(value, float) and not math.isfinite(value) else value
