"""The control core's tuning: control_core/controller.toml, validated, as one frozen Tuning.

The packaged controller.toml is both the defaults and the schema: each entry there has its value, its
unit, its valid range and what it does. An override file sets values alone, by section and key, and is
checked against the packaged ranges; an unknown section or key, a value of the wrong shape or outside its
range is a ConfigError that names the file, the entry, the value and what would be accepted. Each section
is one frozen dataclass below, the settings of one piece of control_core.core; the pieces take theirs at
construction, so nothing on the 1 kHz path reads a file or a dict.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple, get_type_hints

from control_core.errors import ConfigError

DEFAULTS = Path(__file__).with_name("controller.toml")

Pair = tuple[float, float]


def _ascending(section: str, settings: object, *names: str) -> None:
    """A ConfigError unless each named pair of `settings` is [low, high] with low < high (a band or a fade)."""
    for name in names:
        low, high = getattr(settings, name)
        if not low < high:
            raise ConfigError(f"[{section}] {name}", [low, high], "[low, high] with low < high")


@dataclass(frozen=True)
class TorqueSettings:
    """[torque]: control_core.torque_pipeline."""

    ramp_s: float
    crossfade_s: float
    fault_hold_s: float
    traction_damping: float
    traction_hold_s: float
    base_hold_damping: float


@dataclass(frozen=True)
class GoalSettings:
    """[goals]: control_core.goal_shaping."""

    hand_speed: float
    jump_speed: float
    jump_distance: float
    target_rate_tau_s: float
    target_rate_margin: float
    com_speed: float
    posture_speed: float
    gain_tau_s: float


@dataclass(frozen=True)
class ShapingSettings:
    """[shaping]: control_core.modifiers.arm_shaping."""

    posture_shaped: float
    posture_at_rest: float
    at_rest_after_s: float
    max_s: float


@dataclass(frozen=True)
class ParkingSettings:
    """[parking]: control_core.modifiers.parking."""

    speed: float
    unpark_speed: float
    after_s: float
    kp: float
    unpark_hand_error: float

    def __post_init__(self) -> None:
        if not self.speed <= self.unpark_speed:
            raise ConfigError("[parking] speed", self.speed, f"at most unpark_speed = {self.unpark_speed:g} m/s")


@dataclass(frozen=True)
class LeadSettings:
    """[lead]: control_core.modifiers.lead."""

    force: float
    admittance: float
    damping: float
    max_accel: float
    max_speed: float
    heading_yield_force: Pair

    def __post_init__(self) -> None:
        _ascending("lead", self, "heading_yield_force")


@dataclass(frozen=True)
class ModeSettings:
    """[modes]: control_core.modes."""

    guide_com_gains: Pair
    goal_hand_gains: Pair
    posture_ke: float


@dataclass(frozen=True)
class SupportSettings:
    """[support]: control_core.limits.support_guard."""

    min_normal_force: float
    lead_load_swing: float
    lead_swing_free_m: float
    lead_swing_per_m: float


@dataclass(frozen=True)
class TiltSettings:
    """[tilt]: control_core.modifiers.tilt."""

    cutoff_hz: Pair
    load_n: Pair

    def __post_init__(self) -> None:
        _ascending("tilt", self, "cutoff_hz", "load_n")


@dataclass(frozen=True)
class HandForceSettings:
    """[hand_force]: control_core.hand_force."""

    cutoff_hz: float


class Entry(NamedTuple):
    """One setting as the packaged file describes it: value (a number or a pair), unit, range [low, high], doc."""

    section: str
    key: str
    value: float | Pair
    unit: str
    low: float
    high: float
    doc: str


@dataclass(frozen=True)
class Tuning:
    """Every section of controller.toml. entries: each setting with its unit, range and doc, in file order (for a
    log line and the UI); source: the file the values came from (the override's, where one was given)."""

    torque: TorqueSettings
    goals: GoalSettings
    shaping: ShapingSettings
    parking: ParkingSettings
    lead: LeadSettings
    modes: ModeSettings
    support: SupportSettings
    tilt: TiltSettings
    hand_force: HandForceSettings
    entries: tuple[Entry, ...] = ()
    source: str = str(DEFAULTS)

    def summary(self) -> str:
        """One line: every setting as section.key=value unit."""
        return "; ".join(f"{e.section}.{e.key}={_shown(e.value)}{' ' + e.unit if e.unit else ''}" for e in self.entries)


def _sections() -> dict[str, type]:
    """{section name: its settings class}, in Tuning's field order."""
    hints = get_type_hints(Tuning)
    return {f.name: hints[f.name] for f in dataclasses.fields(Tuning) if f.name not in ("entries", "source")}


def _shown(value: float | Pair) -> str:
    return f"[{value[0]:g}, {value[1]:g}]" if isinstance(value, tuple) else f"{value:g}"


def _read(path: Path) -> dict[str, Any]:
    try:
        return tomllib.loads(path.read_text())
    except OSError as exc:
        raise ConfigError("tuning file", str(path), f"a readable TOML file ({exc.strerror})") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("tuning file", str(path), f"valid TOML ({exc})") from exc


def _checked(where: str, value: object, is_pair: bool, low: float, high: float, unit: str) -> float | Pair:
    """value as a float (or a pair of floats), each a finite number in [low, high]."""
    shape = "a pair [a, b] of numbers" if is_pair else "a number"
    valid = f"{shape} in [{low:g}, {high:g}]{' ' + unit if unit else ''}"
    items = value if is_pair and isinstance(value, list) and len(value) == 2 else [value]
    if is_pair != (items is value):
        raise ConfigError(where, value, valid)
    for item in items:
        if isinstance(item, bool) or not isinstance(item, (int, float)) or not math.isfinite(item):
            raise ConfigError(where, value, valid)
        if not low <= item <= high:
            raise ConfigError(where, value, valid)
    floats = tuple(float(item) for item in items)
    return floats if is_pair else floats[0]


def _schema() -> list[Entry]:
    """The packaged file's entries, each checked for its fields and its default in its own range."""
    raw, entries, where = _read(DEFAULTS), [], str(DEFAULTS)
    for section, cls in _sections().items():
        table = raw.get(section)
        hints = get_type_hints(cls)
        for field in dataclasses.fields(cls):
            spec = (table or {}).get(field.name)
            name = f"{where} [{section}] {field.name}"
            if not (isinstance(spec, dict) and {"value", "unit", "range", "doc"} <= spec.keys()):
                raise ConfigError(name, spec, "a table with value, unit, range and doc")
            low, high = (float(x) for x in spec["range"])
            value = _checked(name, spec["value"], hints[field.name] == Pair, low, high, spec["unit"])
            entries.append(Entry(section, field.name, value, spec["unit"], low, high, spec["doc"]))
    return entries


def load_tuning(overrides: Path | str | None = None) -> Tuning:
    """The packaged tuning, with the values of the file `overrides` (sections and keys of controller.toml) over it.

    Raises ConfigError for an unreadable or malformed file, an unknown section or key, or a value outside
    its range (naming the file, the entry, the value and the valid range)."""
    entries = _schema()
    source = str(DEFAULTS)
    if overrides is not None:
        path = Path(overrides)
        source = str(path)
        by_name = {(e.section, e.key): i for i, e in enumerate(entries)}
        for section, table in _read(path).items():
            if section not in _sections() or not isinstance(table, dict):
                raise ConfigError(f"{path} section", section, f"one of {', '.join(_sections())}")
            for key, value in table.items():
                index = by_name.get((section, key))
                if index is None:
                    keys = [e.key for e in entries if e.section == section]
                    raise ConfigError(f"{path} [{section}] key", key, f"one of {', '.join(keys)}")
                e = entries[index]
                checked = _checked(
                    f"{path} [{section}] {key}", value, isinstance(e.value, tuple), e.low, e.high, e.unit
                )
                entries[index] = e._replace(value=checked)
    sections = {
        name: cls(**{e.key: e.value for e in entries if e.section == name}) for name, cls in _sections().items()
    }
    return Tuning(**sections, entries=tuple(entries), source=source)
