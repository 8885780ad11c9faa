"""The envelope grid: its cases, its targets, and one real case run headless."""

from __future__ import annotations

import math

import numpy as np
import pytest

import models
from control_core.intent import HandMode
from workstation.envelope import (
    DEFAULT_FRONT_M,
    Case,
    Row,
    grid,
    matching,
    quick_grid,
    run_case,
    start_x,
    targets,
    worst_of,
)
from workstation.errors import WorkstationError
from workstation.operator import GuidePath


def row(**values) -> Row:
    base = dict(
        case="x",
        com_max_mm=1.0,
        com_rms_mm=0.5,
        least_load_n=20.0,
        zero_load_ms=0.0,
        heading_max_deg=0.1,
        hand_end_cm=math.nan,
        travel_m=1.0,
        end_speed_mps=0.0,
        tipped=False,
        realtime_factor=2.0,
    )
    return Row(**(base | values))


def test_the_grid_has_every_case_the_envelope_names_once():
    cases = grid()
    assert len({c.name for c in cases}) == len(cases)
    leads = [c for c in cases if c.kind == "lead" and not c.angle_deg]
    assert {(c.scene, c.mode, c.speed, c.front_m) for c in leads} == {
        (s, m, v, f)
        for s in ("slope8", "slope12")
        for m in HandMode
        for v in (0.25, 0.45, 0.6)
        for f in (0.6, 1.0, 1.8)
    }
    assert {c.scene for c in cases if c.angle_deg == 15.0} == {"slope8", "slope12"}
    pulls = [c for c in cases if c.kind == "pull"]
    assert {(c.on_ramp, c.force_n, c.direction_deg) for c in pulls} == {
        (r, f, d) for r in (False, True) for f in (20.0, 60.0) for d in (0.0, 90.0, 180.0, 270.0)
    }
    assert [c.kind for c in cases].count("flat") == 1
    assert set(quick_grid()) <= set(cases)


def test_match_picks_the_cases_whose_name_holds_any_text_in_grid_order():
    cases = grid()
    assert matching(cases, []) == cases
    picked = matching(cases, ["FLAT LEAD", "slope12 goal 0.6"])
    assert [c.name for c in picked] == [c.name for c in cases if "flat lead" in c.name or "slope12 goal 0.6" in c.name]
    assert len(picked) == 1 + 3  # the flat lead, and slope12 goal at 0.6 m/s from three starts
    assert matching(cases, ["pull ramp 60", "pull ramp 60 N at 90"]) == tuple(
        c for c in cases if c.kind == "pull" and c.on_ramp and c.force_n == 60.0
    )  # a case is listed once
    with pytest.raises(WorkstationError, match="--match 'slope9' names no case"):
        matching(cases, ["flat lead", "slope9"])


def test_starts_put_the_front_wheel_where_the_case_says():
    assert start_x(Case("lead", "slope8", front_m=DEFAULT_FRONT_M)) == 0.0, "the scripted course's start"
    assert start_x(Case("lead", "slope8", front_m=1.8)) == pytest.approx(-0.8)
    ramp = models.terrain("slope8").ramp_start_x
    assert start_x(Case("pull", "slope8", force_n=20, on_ramp=True)) > ramp


@pytest.mark.parametrize(
    ("case", "values", "failed"),
    [
        (Case("lead", "slope8", speed=0.45), {}, []),
        (Case("lead", "slope8", speed=0.45), {"com_max_mm": 5.2}, ["COM 5.2 mm > 5"]),
        (Case("lead", "slope12", speed=0.45), {"com_max_mm": 5.2}, []),
        (Case("lead", "slope8", speed=0.25), {"least_load_n": 0.0, "zero_load_ms": 3.0}, ["a wheel unloaded (3 ms)"]),
        (Case("lead", "slope8", HandMode.GOAL), {"hand_end_cm": 2.5}, ["hand 2.5 cm > 2"]),
        (Case("lead", "slope8", HandMode.GOAL), {"hand_end_cm": math.nan}, ["hand nan cm > 2"]),
        (Case("lead", "slope8", speed=0.6), {"least_load_n": 0.0, "zero_load_ms": 15.0, "com_max_mm": 9.0}, []),
        (Case("lead", "slope8", speed=0.6), {"zero_load_ms": 25.0}, ["a wheel unloaded 25 ms > 20"]),
        (Case("flat", "flat"), {"heading_max_deg": 0.6}, ["heading 0.60 deg > 0.5"]),
        (
            Case("pull", "flat", force_n=20),
            {"end_speed_mps": 0.05, "tipped": True},
            ["tipped", "not at rest (0.050 m/s)"],
        ),
    ],
)
def test_targets(case, values, failed):
    assert targets(case, row(**values)) == failed


def test_a_case_over_shifted_starts_is_as_good_as_its_worst_run():
    case = Case("lead", "slope8", speed=0.45)
    runs = [row(com_max_mm=4.0, least_load_n=12.0), row(com_max_mm=5.5, zero_load_ms=3.0, least_load_n=0.0)]
    worst = worst_of(runs, case)
    assert (worst.com_max_mm, worst.com_max_best_mm, worst.least_load_n, worst.zero_load_ms) == (5.5, 4.0, 0.0, 3.0)
    assert worst.starts == 2 and worst.failed == ["a wheel unloaded (3 ms)", "COM 5.5 mm > 5"]
    assert worst_of([row(), row(tipped=True)], case).failed[0] == "tipped"


def test_a_path_off_the_fall_line_moves_across_it_and_along_x_is_unchanged():
    terrain = models.terrain("slope8")
    start = np.array([0.5, 0.1, 1.0])
    along, diagonal = GuidePath(terrain, start, 0.4), GuidePath(terrain, start, 0.4, angle=math.radians(90))
    along.direction = diagonal.direction = 1
    for _ in range(100):
        point, _ = along.step(1e-3)
        cross, velocity = diagonal.step(1e-3)
    assert point[1] == start[1] and point[0] == pytest.approx(start[0] + 0.04)
    assert cross[0] == pytest.approx(start[0]) and cross[1] == pytest.approx(start[1] + 0.04)
    assert velocity == pytest.approx([0.0, 0.4, 0.0], abs=1e-9)


@pytest.mark.slow  # a closed-loop case
def test_a_small_push_on_the_standing_robot_is_ridden_out():
    r = run_case(Case("pull", "flat", force_n=20.0, direction_deg=0.0))
    assert r.failed == [] and not r.tipped and r.end_speed_mps < 0.02
    assert r.travel_m > 1e-3, "the push moved the base (compliantly)"
    assert r.least_load_n > 50 and math.isnan(r.hand_end_cm)


@pytest.mark.slow  # a closed-loop case
def test_a_hard_pull_across_the_body_turns_the_robot_and_it_comes_to_rest_upright():
    """60 N pulling the hand (ahead of the base, on its right) to the left: the heading lets the pull turn the
    robot instead of the wheels and the arm taking its moment (control_core.modifiers.lead)."""
    r = run_case(Case("pull", "flat", force_n=60.0, direction_deg=90.0))
    print(f"COM max {r.com_max_mm:.1f} mm, heading turn {r.heading_max_deg:.1f} deg, end speed {r.end_speed_mps} m/s")
    assert not r.tipped and r.end_speed_mps < 0.02 and r.failed == []
