"""The plant artifact: write, verify hashes before reading, refuse tampering, step a HybridPlant."""

from __future__ import annotations

import json
import os
import stat

import numpy as np
import pytest

from phevcal.errors import PhevcalError
from phevcal.plant import HybridPlant, list_plants, read_plant, save_plant, verify_plant
from phevcal.residual.estimators import make_estimator
from phevcal.residual.model import ResidualModel

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

VEH = {"name": "toy", "mass_kg": 1000.0}


@pytest.fixture(autouse=True)
def _home(tmp_path, monkeypatch):
    monkeypatch.setenv("PHEVCAL_HOME", str(tmp_path / "art"))


class FakePhysics:
    """Stands in for PhysicsPlant (docs/CONTRACTS.md): coolant rises, engine on above 5 m/s."""

    def __init__(self, batch=None):
        self.batch = batch
        self.dt_s = 1.0

    def reset(self, coolant_temp_c=20.0, **kw):
        B = 1 if self.batch is None else self.batch
        self.t = np.full(B, float(coolant_temp_c))
        return {"coolant_temp_c": self.t.copy()}

    @property
    def state(self):
        return {"coolant_temp_c": self.t.copy()}

    def step(self, speed_mps, accel_mps2, p_bat_req_kw, mode_req=None):
        v = np.asarray(speed_mps, float) * np.ones_like(self.t)
        on = v > 5.0
        self.t = self.t + 0.5 * on
        fuel = np.where(on, 0.1 * v, 0.0)
        sq = (lambda a: float(a[0])) if self.batch is None else (lambda a: a)
        return {"coolant_temp_c": sq(self.t), "fuel_rate_gps": sq(fuel), "eng_on": sq(on),
                "eng_speed_rpm": sq(v * 100.0)}


def _models():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(200, 2))
    y = X[:, 0] * 0.5 + 0.1
    cool = ResidualModel(make_estimator("lstm", hidden_size=4, max_epochs=2), ["eng_speed_rpm", "coolant_dynamic_c"],
                         3, "coolant", unit="degC").fit([(X, y, None)])
    fuel = ResidualModel(make_estimator("mlp", hidden_layer_sizes=(4,), max_epochs=3),
                         ["eng_speed_rpm", "coolant_temp_c"], 2, "fuel", gated=True, unit="g/s")
    fuel.fit([(X, y, np.ones(200, bool))])
    return cool, fuel


def test_save_verify_read_and_immutability(tmp_path):
    cool, fuel = _models()
    r = save_plant("p", VEH, residuals={"coolant": cool, "fuel": fuel}, metrics={"x": 1},
                   lineage={"dataset_hash": "abc"})
    assert r["version"] == "v1" and not r["reused"]
    m = verify_plant(r["path"])
    assert "residual/coolant/weights.pt" in m["files"] and "residual/fuel/model.skops" in m["files"]
    info = read_plant("p")
    assert info["vehicle"] == VEH and info["lineage"]["dataset_hash"] == "abc"
    assert info["residual_specs"]["fuel"]["features"] == ["eng_speed_rpm", "coolant_temp_c"]
    assert "code_version" in info["lineage"]
    # files are read-only; the same content again reuses v1; different content makes v2
    mode = os.stat(os.path.join(r["path"], "metrics.json")).st_mode
    assert not mode & stat.S_IWUSR
    assert save_plant("p", VEH, residuals={"coolant": cool, "fuel": fuel}, metrics={"x": 1},
                      lineage={"dataset_hash": "abc"})["reused"]
    r2 = save_plant("p", VEH, metrics={"x": 2})
    assert r2["version"] == "v2"
    assert [p["version"] for p in list_plants()] == ["v1", "v2"]
    assert read_plant("p@v1")["metrics"] == {"x": 1}


@pytest.mark.parametrize("how", ["edit", "extra", "delete"])
def test_tampered_plant_is_refused_before_reading(how):
    cool, fuel = _models()
    r = save_plant("t", VEH, residuals={"coolant": cool})
    p = os.path.join(r["path"], "residual", "coolant", "model.json")
    os.chmod(p, 0o644)
    if how == "edit":
        d = json.loads(open(p).read())
        d["scaler"]["y_mean"] += 1.0
        open(p, "w").write(json.dumps(d))
        match = "hash mismatch"
    elif how == "extra":
        os.chmod(os.path.dirname(p), 0o755)
        open(os.path.join(os.path.dirname(p), "evil.pkl"), "wb").write(b"x")
        match = "not listed"
    else:
        os.remove(p)
        match = "missing"
    with pytest.raises(PhevcalError, match=match):
        read_plant("t")


def test_hybrid_plant_corrects_and_batches():
    cool, fuel = _models()
    hp = HybridPlant(FakePhysics(), {"coolant": cool, "fuel": fuel})
    hp.reset(coolant_temp_c=20.0)
    outs = [hp.step(v, 0.0, 0.0) for v in [0.0, 8.0, 9.0, 2.0, 10.0]]
    for o in outs:
        assert o["coolant_temp_c"] != o["coolant_temp_dynamic_c"]  # coolant corrected
    assert outs[0]["fuel_rate_gps"] == 0.0 and outs[3]["fuel_rate_gps"] == 0.0  # engine off: no fuel
    assert outs[1]["fuel_rate_gps"] != outs[1]["fuel_rate_physics_gps"]
    # batched: 3 identical plants give the scalar plant's trajectory
    hb = HybridPlant(FakePhysics(batch=3), {"coolant": cool, "fuel": fuel}, batch=3)
    hb.reset(coolant_temp_c=20.0)
    for v, o in zip([0.0, 8.0, 9.0, 2.0, 10.0], outs):
        ob = hb.step(np.full(3, v), np.zeros(3), np.zeros(3))
        np.testing.assert_allclose(ob["coolant_temp_c"], o["coolant_temp_c"], rtol=1e-6)
        np.testing.assert_allclose(ob["fuel_rate_gps"], o["fuel_rate_gps"], rtol=1e-6)
    # reset restarts the residual history: same first output again
    hp.reset(coolant_temp_c=20.0)
    assert hp.step(0.0, 0.0, 0.0)["coolant_temp_c"] == pytest.approx(outs[0]["coolant_temp_c"])


def test_missing_feature_in_plant_output_is_clear():
    cool, _ = _models()
    cool.features = ["egr_temp_c", "coolant_dynamic_c"]
    hp = HybridPlant(FakePhysics(), {"coolant": cool})
    hp.reset()
    with pytest.raises(PhevcalError, match="egr_temp_c"):
        hp.step(1.0, 0.0, 0.0)
