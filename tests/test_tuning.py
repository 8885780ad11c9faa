"""control_core.tuning: controller.toml loads, and a bad override names the file, the entry and the valid range."""

from __future__ import annotations

import dataclasses

import pytest

from control_core.errors import ConfigError
from control_core.tuning import DEFAULTS, load_tuning


def test_the_packaged_file_loads_with_a_unit_range_and_doc_for_every_setting():
    tuning = load_tuning()
    assert tuning.source == str(DEFAULTS)
    assert tuning.parking.kp == 4.0 and tuning.tilt.cutoff_hz == (1.0, 20.0)
    fields = {
        (f.name, g.name)
        for f in dataclasses.fields(tuning)
        if f.name not in ("entries", "source")
        for g in dataclasses.fields(getattr(tuning, f.name))
    }
    assert {(e.section, e.key) for e in tuning.entries} == fields and len(tuning.entries) == len(fields)
    for e in tuning.entries:
        assert e.doc and e.low <= min(e.value if isinstance(e.value, tuple) else (e.value,))
    assert "parking.kp=4 1/s^2" in tuning.summary()


def test_an_override_sets_values_by_section_and_key(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text("[parking]\nkp = 6\n[tilt]\ncutoff_hz = [2.0, 30.0]\n")
    tuning = load_tuning(path)
    assert tuning.parking.kp == 6.0 and isinstance(tuning.parking.kp, float)
    assert tuning.tilt.cutoff_hz == (2.0, 30.0)
    assert tuning.parking.speed == load_tuning().parking.speed  # the rest stays the packaged default
    assert tuning.source == str(path)


@pytest.mark.parametrize(
    ("text", "named", "valid"),
    [
        ("[parking]\nkp = 1000.0\n", "[parking] kp", "in [0, 100] 1/s^2"),
        ("[parking]\nkp = nan\n", "[parking] kp", "in [0, 100]"),
        ("[parking]\nkp = true\n", "[parking] kp", "a number"),
        ("[tilt]\ncutoff_hz = 5.0\n", "[tilt] cutoff_hz", "a pair"),
        ("[tilt]\ncutoff_hz = [30.0, 2.0]\n", "[tilt] cutoff_hz", "low < high"),
        ("[lead]\nheading_yield_force = [50.0, 50.0]\n", "[lead] heading_yield_force", "low < high"),
        ("[parking]\nspeed = 0.08\n", "[parking] speed", "at most unpark_speed"),
        ("[parking]\nkpp = 1.0\n", "[parking] key", "one of speed, unpark_speed"),
        ("[parkin]\nkp = 1.0\n", "section", "one of torque, goals"),
        ("[parking\nkp = 1.0\n", "tuning file", "valid TOML"),
    ],
)
def test_a_bad_override_is_refused_with_what_would_be_accepted(tmp_path, text, named, valid):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as caught:
        load_tuning(path)
    assert named in caught.value.name and valid in caught.value.valid


def test_a_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="readable"):
        load_tuning(tmp_path / "absent.toml")
