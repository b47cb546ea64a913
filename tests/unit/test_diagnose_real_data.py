"""The co2mpas hybrid warm-up log as a diagnosis input: four WLTC phases as tests, estimated torque,
and the coolant target available (fuel and electrical are not: the log has neither)."""

from pathlib import Path

import numpy as np
import pytest

from phevcal.diagnose.real_data import WLTC_PHASES, co2mpas_phases
from phevcal.errors import PhevcalError

LOG = Path(__file__).resolve().parents[1] / "data" / "measured" / "co2mpas_demo_hybrid_wltp_h.csv"


def test_phases_torque_and_targets():
    from phevcal.diagnose.physics_eval import build_evaluator
    from phevcal.vehicles import load_vehicle

    veh = load_vehicle("paper_phev")
    ds = co2mpas_phases(LOG, veh)
    assert ds.tests == [p[0] for p in WLTC_PHASES]
    for name, a, b in WLTC_PHASES:
        f = ds.frame(name)
        assert len(f) == min(b, 1801) - a and f["time_s"].iloc[0] == 0.0
        on = f["eng_speed_rpm"].to_numpy() > 400
        tq = f["eng_torque_nm"].to_numpy()
        assert np.all(tq[~on] == 0.0) and (on.sum() == 0 or np.all(tq[on] > 0))
    # the coolant warms 24.75 -> ~97 degC over the four phases: each phase starts where the last ended
    assert ds.frame("low")["coolant_temp_c"].iloc[0] == pytest.approx(24.75)
    assert ds.frame("extra_high")["coolant_temp_c"].iloc[0] > 80
    _, info = build_evaluator(veh, ds, targets=("fuel", "coolant", "electrical"), heldout=["extra_high"])
    assert info["targets"]["coolant"]["available"] and not info["targets"]["fuel"]["available"]
    assert info["fit_tests"] == ["low", "medium", "high"]


def test_short_log_is_refused(tmp_path):
    lines = LOG.read_text().splitlines()
    short = tmp_path / "short.csv"
    short.write_text("\n".join(lines[:1200]) + "\n")
    with pytest.raises(PhevcalError, match="extra_high phase"):
        co2mpas_phases(short)
