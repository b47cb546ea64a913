"""The dyno driver: tracks the trace within the regulation tolerance, seeded, and a heavier true
vehicle makes it lag more (it drives the true vehicle, feeding forward the nominal one)."""

from __future__ import annotations

import numpy as np
import pytest

from phevcal.cycles import load_cycle
from phevcal.synth.driver import Driver
from phevcal.vehicles import load_vehicle


def _drive(veh_nom, veh_true, seed, cycle="nedc", seconds=None):
    ref = load_cycle(cycle).resample(0.1)
    if seconds:
        import dataclasses
        n = int(seconds * 10)
        ref = dataclasses.replace(ref, time_s=ref.time_s[:n], speed_mps=ref.speed_mps[:n])
    a_ref = np.gradient(ref.speed_mps, ref.time_s)
    d = Driver(veh_nom, veh_true, np.random.default_rng(seed))
    v = np.array([d.step(vr, ar, 0.1)[0] for vr, ar in zip(ref.speed_mps, a_ref)])
    return ref, v


def test_tracks_nedc_within_tolerance_and_distance():
    veh = load_vehicle("paper_phev")
    ref, v = _drive(veh, veh, 0)
    err = np.abs(v - ref.speed_mps)
    assert np.percentile(err, 99) < 2 / 3.6            # +/- 2 km/h (WLTP tolerance band)
    dist = np.trapezoid(v, ref.time_s) / 1000
    assert dist == pytest.approx(ref.distance_km, rel=0.01)
    assert np.all(v >= 0) and np.all(v[ref.speed_mps == 0][-50:] == 0)


def test_seeded_and_true_mass_matters():
    veh = load_vehicle("paper_phev")
    _, a = _drive(veh, veh, 1, "udds", 300)
    _, b = _drive(veh, veh, 1, "udds", 300)
    _, c = _drive(veh, veh, 2, "udds", 300)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    heavy = veh.with_updates({"vehicle.mass_kg": 2300.0})
    ref, v_h = _drive(veh, heavy, 1, "udds", 300)
    acc = np.gradient(ref.speed_mps, ref.time_s) > 0.5
    # a heavier true car falls behind on accelerations until the PI catches up
    assert np.mean((ref.speed_mps - v_h)[acc]) > np.mean((ref.speed_mps - a)[acc]) + 0.05
