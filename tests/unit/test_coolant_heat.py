"""The coolant heated by the corrected fuel (fit-residual --coolant-heat, phevcal.residual.coupled).

The pieces that must agree with each other: PhysicsPlant's ``heat_fuel_gps`` (both backends), the
HybridPlant coupling (last step's fuel correction heats this step), and the residual room's replay
with a heat-fuel array or a step hook (what ``hybrid_replay`` evaluates the plant with).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from phevcal.physics.plant import PhysicsPlant
from phevcal.plant import HybridPlant
from phevcal.vehicles import load_vehicle

VEH = load_vehicle("paper_phev")


def _drive(plant, n=60, **kw):
    plant.reset(soc_frac=0.3, coolant_temp_c=30.0, ambient_temp_c=20.0)
    outs = []
    for k in range(n):
        # a steady cruise with a battery charge request: the engine runs
        outs.append(plant.step(14.0, 0.0, -15.0, **kw))
    return outs


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_heat_fuel_heats_the_coolant_but_is_not_reported(backend):
    pytest.importorskip("numba") if backend == "numba" else None
    a = _drive(PhysicsPlant(VEH, backend=backend))
    b = _drive(PhysicsPlant(VEH, backend=backend), heat_fuel_gps=0.3)
    assert all(o["eng_on"] for o in a[5:])
    # the heat fuel is not reported: the same fuel on the first step (later the warmer coolant
    # lowers the cold-engine fuel term a little); hotter coolant (0.3 g/s of waste heat more)
    assert b[0]["fuel_rate_gps"] == a[0]["fuel_rate_gps"]
    assert b[-1]["fuel_rate_gps"] == pytest.approx(a[-1]["fuel_rate_gps"], rel=0.02)
    assert b[-1]["coolant_temp_c"] > a[-1]["coolant_temp_c"] + 0.5
    # the extra heat is exactly 0.3 g/s x LHV through the same heat balance: q_net grows by
    # (1 - exhaust share) x 0.3 x LHV on the first step (same coolant state, engine on)
    th, lhv = VEH.engine.thermal, VEH.engine.mvm.lhv_kj_per_g
    k = next(i for i, o in enumerate(a) if o["eng_on"])
    assert b[k]["q_net_kw"] - a[k]["q_net_kw"] == pytest.approx((1 - th.exhaust_heat_frac) * 0.3 * lhv, rel=1e-6)


def test_heat_fuel_backends_agree():
    pytest.importorskip("numba")
    a = _drive(PhysicsPlant(VEH, backend="numpy"), heat_fuel_gps=0.2)
    b = _drive(PhysicsPlant(VEH, backend="numba"), heat_fuel_gps=0.2)
    np.testing.assert_allclose([o["coolant_temp_c"] for o in a], [o["coolant_temp_c"] for o in b], rtol=1e-9)


class _ConstFuel:
    """A fuel residual model adding a constant while the engine runs (stands in for a fitted one)."""

    def __init__(self, d):
        self.d, self.features, self.target = d, ["eng_speed_rpm"], "fuel"

    def stepper(self, batch):
        d = self.d

        class S:
            def reset(self):
                pass

            def step(self, x, gate=None):
                return np.full(len(x), d)
        return S()


def test_hybrid_plant_heats_its_coolant_with_its_corrected_fuel():
    def run(heat, d):
        hp = HybridPlant(PhysicsPlant(VEH), {"fuel": _ConstFuel(d)}, {"plant": {"coolant_heat": heat}})
        return _drive(hp, 40)
    plain, coupled = run("physics", 0.4), run("corrected_fuel", 0.4)
    # the fuel output is corrected either way; only the coupled plant's coolant gets its heat
    assert coupled[10]["fuel_rate_gps"] == pytest.approx(coupled[10]["fuel_rate_physics_gps"] + 0.4)
    assert coupled[-1]["coolant_temp_c"] > plain[-1]["coolant_temp_c"] + 0.5
    # a correction of zero couples nothing: the same trajectory as the plain plant
    zero = run("corrected_fuel", 0.0)
    np.testing.assert_allclose([o["coolant_temp_c"] for o in zero], [o["coolant_temp_c"] for o in plain])
    # batched: the same as the scalar plant
    hb = HybridPlant(PhysicsPlant(VEH, batch=2), {"fuel": _ConstFuel(0.4)}, {"plant": {"coolant_heat": "corrected_fuel"}},
                     batch=2)
    hb.reset(soc_frac=np.full(2, 0.3), coolant_temp_c=np.full(2, 30.0), ambient_temp_c=np.full(2, 20.0))
    for o in coupled:
        ob = hb.step(np.full(2, 14.0), np.zeros(2), np.full(2, -15.0))
    np.testing.assert_allclose(ob["coolant_temp_c"], coupled[-1]["coolant_temp_c"], rtol=1e-9)


def test_unknown_coolant_heat_setting_is_refused():
    from phevcal.errors import PhevcalError
    with pytest.raises(PhevcalError, match="coolant_heat"):
        HybridPlant(PhysicsPlant(VEH), {}, {"plant": {"coolant_heat": "exhaust"}})


def _log(n=240):
    t = np.arange(n, dtype=float)
    on = (t % 80) > 20
    return pd.DataFrame({"time_s": t, "eng_speed_rpm": np.where(on, 2200.0, 0.0),
                         "eng_torque_nm": np.where(on, 90.0, 0.0), "ambient_temp_c": 20.0,
                         "veh_speed_mps": 12.0})


def test_replay_heat_fuel_array_and_hook_agree():
    from phevcal.residual.replay import replay
    f = _log()
    start = {"coolant_temp_c": 25.0, "ambient_temp_c": 20.0}
    plain = replay(VEH, f, start=start)
    on = plain["eng_on"].to_numpy()
    d = 0.25
    # the hook returns next step's heat fuel (the plant's one-step delay); the array is that, precomputed
    hooked = replay(VEH, f, start=start, heat_fuel=lambda k, row: d if row["eng_on"] else 0.0)
    arr = replay(VEH, f, start=start, heat_fuel=np.r_[0.0, np.where(on, d, 0.0)[:-1]])
    np.testing.assert_allclose(hooked["coolant_model_c"], arr["coolant_model_c"], rtol=1e-12)
    assert hooked["coolant_model_c"].iloc[-1] > plain["coolant_model_c"].iloc[-1] + 0.3
    np.testing.assert_allclose(hooked["fuel_a_gps"], plain["fuel_a_gps"], rtol=0, atol=0.05)
    # a total heat fuel equal to the model's own fuel changes nothing
    same = replay(VEH, f, start=start, heat_fuel_total=plain["fuel_a_gps"].to_numpy())
    np.testing.assert_allclose(same["coolant_model_c"], plain["coolant_model_c"], rtol=1e-12)
