"""The thermal calibration with the plant's declared effects and the sensor lag inside the fit.

A warm-up log made by a vehicle whose engine burns extra fuel after every start (a declared
post-start enrichment) and whose coolant is read through an 8 s sensor: calibrated without the
effect, the thermal mass absorbs the missing heat; with it (and the lag fitted jointly), the mass
and the lag come back.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("phevcal.physics.plant")

from tests.unit.test_residual_replay import _drive  # noqa: E402

START = {"coolant_temp_c": 22.0, "oil_temp_c": 22.0, "ambient_temp_c": 20.0}
MASS = "engine.thermal.mass_kg"
TAU = "engine.thermal.coolant_sensor_tau_s"


class _DS:
    def test(self, tid):
        return {"start": START}


def _log():
    from phevcal.physics.declared import DeclaredEffect, Term
    from phevcal.residual.replay import replay
    from phevcal.vehicles import load_vehicle

    truth = load_vehicle("paper_phev").with_updates({TAU: 8.0})
    eff = DeclaredEffect("post_start", "fuel_rate_gps",
                         terms=[Term("t_since_engine_start_s", "exp_decay", {"tau_s": 60.0}, coef=0.6)])
    drive = _drive(truth, [eff], n=600)
    frame = drive[["time_s", "veh_speed_mps", "eng_speed_rpm", "eng_torque_nm", "ambient_temp_c"]].copy()
    frame.loc[~drive["eng_on"].to_numpy(bool), "eng_speed_rpm"] = 0.0
    r = replay(truth, frame, start=START, effects=[eff.to_dict()])
    frame["coolant_temp_c"] = r["coolant_dynamic_c"].to_numpy()  # as the 8 s sensor reads it
    return truth, eff, frame


def test_declared_effects_and_joint_lag_recover_mass_and_lag():
    from phevcal.calibrate.thermal import calibrate_thermal
    from phevcal.vehicles import load_vehicle

    truth, eff, frame = _log()
    mass_true = float(truth.engine.thermal.mass_kg)
    start = load_vehicle("paper_phev").with_updates({MASS: 0.7 * mass_true})  # no lag, wrong mass
    frames = {"a": frame}
    without = calibrate_thermal(start, _DS(), ["a"], [], frames, paths=[MASS], joint_sensor=True)
    with_eff = calibrate_thermal(start, _DS(), ["a"], [], frames, paths=[MASS], joint_sensor=True,
                                 effects=[eff.to_dict()])
    m0, m1 = without["parameters"][MASS]["value"], with_eff["parameters"][MASS]["value"]
    tau1 = with_eff["parameters"][TAU]["value"]
    assert abs(m1 - mass_true) < 0.02 * mass_true, m1
    assert abs(tau1 - 8.0) < 0.8, tau1
    assert m0 < 0.95 * mass_true  # without the extra heat, a lighter engine stands in for it
    assert with_eff["error_after"]["train"]["rmse"] < 0.5 * without["error_after"]["train"]["rmse"]
    assert with_eff["effects"] == ["post_start"]
    # no effects, no joint lag: the same numbers as before this option existed (nothing extra added)
    plain = calibrate_thermal(start, _DS(), ["a"], [], frames, paths=[MASS])
    assert TAU not in plain["parameters"] and "effects" not in plain
    # "before" of the joint fit is the start model without a lag (not the 5 s the optimiser starts at)
    seq = calibrate_thermal(start, _DS(), ["a"], [], frames, paths=[MASS], effects=[eff.to_dict()])
    assert with_eff["error_before"]["train"]["rmse"] == pytest.approx(seq["error_before"]["train"]["rmse"], rel=1e-12)


def test_thermal_params_option():
    from phevcal.calibrate.thermal import PATHS
    from phevcal.cli.calibrate_cmd import thermal_paths
    from phevcal.errors import PhevcalError

    assert thermal_paths(None) is None
    assert thermal_paths("+thermostat_open_c") == PATHS + ["engine.thermal.thermostat_open_c"]
    assert thermal_paths("mass_kg,engine.thermal.exhaust_heat_frac") == ["engine.thermal.mass_kg",
                                                                          "engine.thermal.exhaust_heat_frac"]
    with pytest.raises(PhevcalError, match="thermal-params"):
        thermal_paths("mass_kg,+thermostat_open_c")     # mixed
    with pytest.raises(PhevcalError, match="thermal-params"):
        thermal_paths("+no_such_field")
