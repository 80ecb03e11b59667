"""The one TOML reader: every data file (vehicle, scenario, gains, sensors) is read and checked the same way."""

import pytest

from twisttilt.control.gains import GainFileError, load_gains
from twisttilt.files import TableReader, read_toml
from twisttilt.scenarios import ScenarioError, load_scenario
from twisttilt.vehicle import VehicleFileError, load_vehicle
from twisttilt.vehicle.loader import vehicle_path


class _Bad(ValueError):
    pass


def test_a_byte_order_mark_is_accepted(tmp_path):
    """Windows editors save UTF-8 with a BOM; the vehicle read back is the same vehicle."""
    p = tmp_path / "bom.toml"
    p.write_bytes(b"\xef\xbb\xbf" + vehicle_path("twist-tilt-quad").read_bytes())
    assert load_vehicle(p) == load_vehicle("twist-tilt-quad")
    assert read_toml(p, kind="vehicle", error=_Bad)["name"] == "twist-tilt-quad"


@pytest.mark.parametrize(("load", "error", "kind"), [
    (load_vehicle, VehicleFileError, "vehicle"), (load_scenario, ScenarioError, "scenario"),
    (load_gains, GainFileError, "gain"),
])
def test_every_reader_names_the_file_for_bad_bytes_and_bad_toml(tmp_path, load, error, kind):
    latin = tmp_path / "latin.toml"
    latin.write_bytes(b'name = "caf\xe9"\n')
    with pytest.raises(error, match=rf"{latin}: not a UTF-8 text file"):
        load(latin)
    broken = tmp_path / "broken.toml"
    broken.write_text("schema = = 1\n")
    with pytest.raises(error, match=rf"{broken}: not a valid TOML file"):
        load(broken)
    with pytest.raises(error, match=rf"no such {kind} file"):
        read_toml(tmp_path / "absent.toml", kind=kind, error=error)


def test_value_source_accessor_records_provenance_and_names_the_key(tmp_path):
    r = TableReader(tmp_path / "x.toml", error=_Bad)
    tbl = {"a_m": {"value": 1.5, "source": "assumed: a reason"}, "n": {"value": 3, "source": "dissertation §1"},
           "b": {"value": 2.5, "source": "dissertation"}}
    assert r.number(tbl, "a_m", "t.", lo=0, unit="m") == 1.5
    assert r.whole(tbl, "n", "t.", unit="ticks") == 3
    assert r.provenance == {"t.a_m": "assumed: a reason", "t.n": "dissertation §1"}
    with pytest.raises(_Bad, match=r"x\.toml: key 't\.b': expected a whole number of ticks"):
        r.whole(tbl, "b", "t.", unit="ticks")
    with pytest.raises(_Bad, match=r"key 't\.zz': unknown key"):
        r.only({**tbl, "zz": 1}, set(tbl), "t.")


def test_check_output_path_refuses_what_cannot_be_written_before_any_work(tmp_path):
    from twisttilt.errors import InputError
    from twisttilt.files import check_output_path

    a_file = tmp_path / "a.txt"
    a_file.write_text("x")
    (tmp_path / "folder").mkdir()
    for path, folder, words in [(a_file / "x.toml", False, "is a file, not a folder"),
                                (a_file / "deeper" / "x", True, "is a file, not a folder"),
                                (tmp_path / "folder", False, "it is a folder"),
                                (a_file, True, "it is a file"),
                                ("", False, "expected the name")]:
        with pytest.raises(InputError, match=words):
            check_output_path(path, error=InputError, option="--out", folder=folder)
    new = tmp_path / "new" / "v.toml"
    assert check_output_path(new, error=InputError, option="--out") == new
    assert not (tmp_path / "new").exists()  # checked, nothing made
