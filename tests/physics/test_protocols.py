"""The seams later work plugs into: the Plant and Controller protocols, fly() with a user's controller, and the
LogSchema that names every log column once and reads the names back."""

from __future__ import annotations

import dataclasses as dc
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from twisttilt.clock import Rates
from twisttilt.control import Controller, SchemeController
from twisttilt.models.design.plant import RigidBodyPlant
from twisttilt.models.effects import Effects
from twisttilt.models.plant import Plant
from twisttilt.scenarios import load_scenario
from twisttilt.sim.bench import fly_bench
from twisttilt.sim.logschema import Column, LogSchema
from twisttilt.sim.loop import RunConfig, fly, scheme_controller

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
MB_SHORT_S = 3.0  # multibody: long enough for lift-off and the first set-points


def _example(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses resolve their annotations through it
    spec.loader.exec_module(module)
    return module


class CountingController:
    """A user's controller object that delegates to the scheme and counts its calls and batch shapes."""

    def __init__(self, inner: Controller) -> None:
        self.inner, self.calls, self.shapes = inner, 0, set()

    def initial_memory(self, batch_shape):
        self.shapes.add(tuple(batch_shape))
        return self.inner.initial_memory(batch_shape)

    def step(self, measurement, reference, memory):
        self.calls += 1
        self.shapes.add(measurement.p_WB_m.shape)
        return self.inner.step(measurement, reference, memory)


@pytest.fixture(scope="module")
def composite():
    return load_scenario("composite-40s")


def test_both_plants_and_the_schemes_implement_the_protocols(vehicle):
    from twisttilt.models.multibody.plant import MultibodyPlant

    design = RigidBodyPlant(vehicle, n=2, rates=Rates(physics_hz=100), initial_poses=np.zeros((2, 6)))
    multibody = MultibodyPlant([vehicle], rates=Rates(physics_hz=1000), initial_poses=np.zeros((1, 6)),
                               effects=Effects(), seeds=[0])
    for plant, n in ((design, 2), (multibody, 1)):
        assert isinstance(plant, Plant) and plant.n == n
        meas = plant.observe()
        assert meas.p_WB_m.shape == (n, 3) and meas.R_WB.shape == (n, 3, 3)
        joint, omega = plant.actuator_state()
        assert joint.shape == (n, 4, 2) and omega.shape == (n, 4)
        assert plant.failure() == (None,) * n
    assert design.log_arrays() == {} and set(multibody.log_arrays()) >= {"supply_V", "prop_charge_As"}
    assert isinstance(scheme_controller(vehicle, RunConfig()), Controller)


@pytest.mark.parametrize("scheme", ["12-input", "6-input"])
def test_an_explicit_scheme_controller_is_the_default_bit_for_bit(vehicle, composite, scheme):
    config = RunConfig(scheme=scheme)
    counting = CountingController(SchemeController.for_vehicle(vehicle, scheme=scheme, dt_s=config.rates.control_dt_s))
    a = fly(vehicle, composite, config).log.to_frame()
    b = fly(vehicle, composite, config, controller=counting).log.to_frame()
    assert list(a.columns) == list(b.columns)
    for c in a.columns:
        np.testing.assert_array_equal(a[c].to_numpy(), b[c].to_numpy(), err_msg=c)
    assert counting.calls == len(a) == 4001  # once per 100 Hz tick, the last one included
    assert counting.shapes == {(1,), (1, 3)}  # fly() is the n = 1 batch


def test_a_user_controller_flies_composite_40s_on_the_design_model(vehicle, composite):
    pd = _example("own_controller").PDController.for_vehicle(vehicle)
    r = fly(vehicle, composite, RunConfig(), controller=pd)
    assert r.completed, r.failure_message
    f = r.log.to_frame()
    assert len(f) == 4001
    err_cm = 100 * np.abs(f[["x_m", "y_m", "z_m"]].to_numpy() - f[["x_ref_m", "y_ref_m", "z_ref_m"]].to_numpy())
    assert err_cm.max() < 15.0  # a PD without integrators: not the scheme's tracking, but it flies the course
    default = fly(vehicle, composite, RunConfig()).log.to_frame()
    assert not np.array_equal(f["x_m"].to_numpy(), default["x_m"].to_numpy())  # really another controller


def test_a_user_controller_flies_on_the_multibody_model(vehicle, composite):
    pd = _example("own_controller").PDController.for_vehicle(vehicle)
    counting = CountingController(pd)
    r = fly(vehicle, dc.replace(composite, duration_s=MB_SHORT_S), RunConfig(fidelity="multibody"),
            controller=counting)
    assert r.completed, r.failure_message
    assert counting.calls == len(r.log) == round(MB_SHORT_S * 100) + 1
    z = r.log.columns["z_m"]
    assert z.max() > 0.1  # lifted off the platform and climbing to the first set-point


def test_the_schema_names_the_columns_fly_writes_and_reads_them_back(vehicle, composite):
    short = dc.replace(composite, duration_s=0.2)
    for config in (RunConfig(), RunConfig(fidelity="multibody")):
        cols = list(fly(vehicle, short, config).log.columns)
        schema = LogSchema.from_columns(cols)
        assert schema.arms == (1, 2, 3, 4)
        assert schema.joints(1) == tuple(j.name for j in vehicle.arms[0].joints)
        assert list(schema.flight_columns()) == cols  # names and order round-trip
        alpha = vehicle.arms[0].joints[0].name
        assert schema.joint_column(3, alpha, cmd=True) in cols and schema.omega_column(4) in cols
        assert schema.parse(schema.joint_column(2, alpha, cmd=True)) == Column("cmd_rad", 2, alpha)
        assert schema.parse("omega_rad_s_4") == Column("omega_rad_s", 4)
        assert schema.parse("x_meas_m") == Column("x_meas_m")
        with pytest.raises(ValueError, match="not a column"):
            schema.parse("omega_rad_s_5")
    assert dict(schema.extras)["joint_current_A"] == "joint" and dict(schema.extras)["supply_V"] == "vehicle"
    assert schema.parse(f"{alpha}_current_A_2") == Column("current_A", 2, alpha)
    assert schema.parse("prop_charge_As_3") == Column("prop_charge_As", 3)
    assert schema.extra_column("prop_charge_As", 3) == "prop_charge_As_3"


def test_the_bench_log_is_named_by_the_schema(vehicle):
    scenario = dc.replace(load_scenario("single-arm-75"), duration_s=0.1)
    cols = list(fly_bench(vehicle, scenario, RunConfig(fidelity="multibody")).log.columns)
    schema = LogSchema.from_columns(cols)
    assert schema.arms == (1,)
    assert list(schema.bench_columns()) == cols
    assert schema.joint_column(1, schema.joints(1)[0], ref=True) in cols
