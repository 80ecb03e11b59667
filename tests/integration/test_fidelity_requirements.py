"""A vehicle the design model flies but the multibody model cannot (no motors, supply or contact geometry) is
refused before any work with one line naming its file and what it lacks (issue 14: per-fidelity checks)."""

import dataclasses
import re

import pytest

from twisttilt.app.cli import main
from twisttilt.sim.loop import RunConfig, fly
from twisttilt.vehicle.loader import vehicle_path
from twisttilt.vehicle.params import VehicleError, multibody_gaps, require_multibody

SHORT = 'schema = 1\nname = "short"\ndescription = "test"\nduration_s = 1.0\n[[setpoints]]\nt_s = 0.5\nz_m = 0.1\n'


def _without(text: str, *, supply: bool = False, motors: bool = False) -> str:
    if motors:
        text = re.sub(r"(?m)^\s*motor\s*=.*\n", "", text)
    if supply:
        lines, out, skip = text.splitlines(), [], False
        for line in lines:
            if line.strip().startswith("[supply"):
                skip = True
                continue
            if skip and line.strip().startswith("["):
                skip = False
            if not skip:
                out.append(line)
        text = "\n".join(out) + "\n"
    return text


def test_the_shipped_vehicle_has_everything_the_multibody_model_needs(vehicle):
    assert multibody_gaps(vehicle) == ()
    require_multibody(vehicle)


def test_each_gap_is_named(vehicle):
    arm = vehicle.arms[1]
    joint = dataclasses.replace(arm.joints[0], motor=None, loop=None)
    arms = list(vehicle.arms)
    arms[1] = dataclasses.replace(arm, joints=(joint, *arm.joints[1:]),
                                  rotor=dataclasses.replace(arm.rotor, motor=None))
    bare = dataclasses.replace(vehicle, arms=tuple(arms), supply=None, collision=None)
    gaps = multibody_gaps(bare)
    assert len(gaps) == 5
    text = " | ".join(gaps)
    for word in (f"arm {arm.name} joint {joint.name}: no gearmotor", "no position loop", f"arm {arm.name} rotor",
                 "[supply]", "[collision]"):
        assert word in text
    with pytest.raises(VehicleError, match="cannot fly on the multibody model"):
        require_multibody(bare)
    # The API refuses before building the plant; the design model flies the same vehicle.
    from twisttilt.scenarios import load_scenario

    scen = dataclasses.replace(load_scenario("hover"), duration_s=0.5)
    with pytest.raises(VehicleError):
        fly(bare, scen, RunConfig(fidelity="multibody"))
    assert fly(bare, scen, RunConfig(fidelity="design")).completed


@pytest.mark.parametrize("what", ["supply", "motors"])
def test_fly_refuses_with_one_line_naming_the_file_and_writes_nothing(tmp_path, capsys, what):
    text = vehicle_path("twist-tilt-quad").read_text(encoding="utf-8")
    path = tmp_path / f"no-{what}.toml"
    path.write_text(_without(text, **{what: True}), encoding="utf-8")
    scen = tmp_path / "short.toml"
    scen.write_text(SHORT)
    out = tmp_path / "run"
    assert main(["fly", "--vehicle", str(path), "--scenario", str(scen), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and "multibody" in err[0] and "Traceback" not in err[0]
    assert not out.exists() and set(tmp_path.iterdir()) == {path, scen}  # nothing written, no temp folder
    assert main(["fly", "--vehicle", str(path), "--scenario", str(scen), "--fidelity", "design", "--out",
                 str(out)]) == 0
    assert (out / "metrics.json").exists()
