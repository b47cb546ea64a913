"""The real-log coolant path runs on the vendored co2mpas warm-up log (tiny budget)."""

from __future__ import annotations

from pathlib import Path

import pytest

LOG = Path(__file__).resolve().parents[1] / "data" / "measured" / "co2mpas_demo_hybrid_wltp_h.csv"
torch = pytest.importorskip("torch")
torch.set_num_threads(1)


def test_coolant_on_real_log_reports_every_phase():
    from phevcal.residual.realdata import coolant_on_log, estimate_torque, load_log
    from phevcal.vehicles import load_vehicle

    f = load_log(LOG)
    assert len(f) == 1801 and f["coolant_temp_c"].iloc[0] == pytest.approx(24.75)
    tq = estimate_torque(load_vehicle("paper_phev"), f)
    on = f["eng_speed_rpm"].to_numpy() > 400
    assert (tq[~on] == 0).all() and (tq[on] > 0).all()
    r = coolant_on_log(LOG, families=["mlp"], history="off", hyper={"mlp": {"max_epochs": 3}})
    splits = {x["split"] for x in r["comparison"]}
    assert splits == {"train", "validation", "test"}
    dyn = {x["split"]: x["mae"] for x in r["comparison"] if x["model"] == "dynamic" and x["mode"] == "free_run"}
    # the thermal calibration was fitted on the training phases and lowers their error
    cal = r["thermal_calibration"]
    assert cal["error_after"]["train"]["rmse"] < cal["error_before"]["train"]["rmse"]
    assert dyn["train"] < r["nominal_physics_mae_c"]["train"]
