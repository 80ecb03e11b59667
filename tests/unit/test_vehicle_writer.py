"""The vehicle-file writer (tomlkit) changes the fitted entries and nothing else: comments, blank lines, key order,
inline comments of other keys and the house spacing of ``{ value = …, source = "…" }`` survive."""

from __future__ import annotations

import tomllib

import pytest

from twisttilt.sysid.writer import VehicleWriteError, base_text, replace_name, replace_values

TEXT = '''# A vehicle file with comments everywhere.
schema = 1
name = "demo"   # the name

[motors.bldc]                       # the propeller motor
# Kv from the data sheet
kv_rpm_V = { value = 320.0, source = "dissertation section 2.2" }
resistance_ohm = { value = 0.05, source = "assumed" }   # keep me

[[arms]]
type = "t"

[[arms]]
type = "t"
'''


def test_only_the_fitted_entry_changes_and_every_comment_survives():
    new = replace_values(TEXT, {"motors.bldc.kv_rpm_V": (331.234567891, "fitted from esc.csv: ± 1 %")})
    old_lines, new_lines = TEXT.splitlines(), new.splitlines()
    assert len(old_lines) == len(new_lines)
    changed = [i for i, (a, b) in enumerate(zip(old_lines, new_lines, strict=True)) if a != b]
    assert changed == [old_lines.index('kv_rpm_V = { value = 320.0, source = "dissertation section 2.2" }')]
    assert new_lines[changed[0]] == 'kv_rpm_V = { value = 331.23457, source = "fitted from esc.csv: ± 1 %" }'
    doc = tomllib.loads(new)
    assert doc["motors"]["bldc"]["kv_rpm_V"] == {"value": 331.23457, "source": "fitted from esc.csv: ± 1 %"}
    assert doc["motors"]["bldc"]["resistance_ohm"]["value"] == 0.05


def test_a_missing_key_is_added_to_its_table_and_the_rest_is_kept():
    new = replace_values(TEXT, {"motors.bldc.no_load_current_A": (0.4, "fitted from x.csv")})
    assert tomllib.loads(new)["motors"]["bldc"]["no_load_current_A"]["value"] == 0.4
    for line in TEXT.splitlines():
        assert line in new.splitlines()


def test_a_source_with_quotes_and_newlines_stays_one_valid_line():
    new = replace_values(TEXT, {"motors.bldc.kv_rpm_V": (1.0, 'fitted "here"\nand there')})
    assert tomllib.loads(new)["motors"]["bldc"]["kv_rpm_V"]["source"] == 'fitted "here" and there'
    assert len(new.splitlines()) == len(TEXT.splitlines())


def test_unknown_tables_arrays_of_tables_and_a_missing_name_are_errors():
    with pytest.raises(VehicleWriteError, match=r"no table \[motors.nope\]"):
        replace_values(TEXT, {"motors.nope.kv_rpm_V": (1.0, "x")})
    with pytest.raises(VehicleWriteError, match=r"no table \[arms\]"):
        replace_values(TEXT, {"arms.type": (1.0, "x")})
    with pytest.raises(VehicleWriteError, match="no top-level name"):
        replace_name("schema = 1\n", "x")
    assert 'name = "other"   # the name' in replace_name(TEXT, "other").splitlines()


def test_the_shipped_vehicle_file_round_trips_unchanged():
    text, _ = base_text("twist-tilt-quad")
    assert replace_values(text, {}) == text
