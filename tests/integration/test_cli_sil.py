"""phevcal sil end to end: two processes over CAN, equal to the in-process run, deadlines, faults."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from phevcal.cli.main import app

runner = CliRunner()


@pytest.fixture(autouse=True)
def _home(tmp_path, monkeypatch):
    monkeypatch.setenv("PHEVCAL_HOME", str(tmp_path / "home"))
    monkeypatch.delenv("PHEVCAL_DB", raising=False)


@pytest.fixture
def short_cycle(tmp_path):
    """The first 150 samples of US06 (149 plant steps: hard accelerations, the engine runs)."""
    from phevcal.cycles import load_cycle

    c = load_cycle("us06")
    p = tmp_path / "us06_150.csv"
    p.write_text("time_s,speed_mps\n" + "".join(f"{t:g},{v:.4f}\n" for t, v in zip(c.time_s[:150], c.speed_mps[:150])))
    return p


def _sil(tmp_path, *args):
    r = runner.invoke(app, ["sil", "--plant", "analytic", "--out", str(tmp_path / "sil"), "--json", *args])
    return r


def _doc(r):
    summary = json.loads(r.stdout)
    doc = json.loads((Path(summary["run_dir"]) / "result.json").read_text())
    return summary, doc


@pytest.mark.parametrize("strategy,bus", [("rule-based", "unix"), ("a-ecms", "tcp"), ("ecms:1.1", "virtual")])
def test_lockstep_equals_in_process(tmp_path, short_cycle, strategy, bus):
    r = _sil(tmp_path, "--strategy", strategy, "--cycle", str(short_cycle), "--bus", bus)
    assert r.exit_code == 0, r.output
    s, doc = _doc(r)
    assert doc["schema"] == "phevcal.sil.result/1"
    assert doc["deadline_misses"] == 0 and doc["fallback_steps"] == 0
    assert doc["cycle"]["steps"] == 149 and len(doc["trajectory"]["soc_frac"]) == 149
    # the bus adds nothing beyond the DBC quantisation: bit-identical to the quantised in-process run
    assert doc["reference"]["quantised"]["identical"] is True
    # and the DBC quantisation keeps it within the stated tolerance of the offline controller
    off = doc["reference"]["offline"]
    assert off["within_tolerance"] is True
    assert off["difference"]["corrected_fuel_rel"] <= off["tolerance"]["corrected_fuel_rel"]
    assert doc["result"]["fuel_g"] > 0
    assert doc["latency"]["n"] == 149 and doc["latency"]["max_s"] < 2.0
    assert sum(doc["latency_hist"]["counts"]) == 149


def test_sil_differs_when_the_strategy_differs(tmp_path, short_cycle):
    """The comparison can fail: a different strategy in the controller gives a different run."""
    a = _doc(_sil(tmp_path, "--strategy", "ecms:0.6", "--cycle", str(short_cycle), "--bus", "virtual:d1"))[1]
    b = _doc(_sil(tmp_path, "--strategy", "ecms:1.9", "--cycle", str(short_cycle), "--bus", "virtual:d2"))[1]
    assert abs(a["result"]["soc_final_frac"] - b["result"]["soc_final_frac"]) > 1e-3


def test_realtime_k10_meets_every_deadline(tmp_path, short_cycle):
    r = _sil(tmp_path, "--strategy", "a-ecms", "--cycle", str(short_cycle), "--realtime", "--speedup", "10",
             "--max-steps", "25")
    assert r.exit_code == 0, r.output
    _, doc = _doc(r)
    assert doc["timing"]["mode"] == "realtime" and doc["timing"]["deadline_s"] == pytest.approx(0.1)
    assert doc["deadline_misses"] == 0
    assert doc["latency"]["max_s"] < 0.1
    assert doc["timing"]["wall_s"] == pytest.approx(2.5, abs=0.5)  # paced: 25 steps x 0.1 s


def test_faults_fall_back_and_report(tmp_path, short_cycle):
    r = _sil(tmp_path, "--strategy", "a-ecms", "--cycle", str(short_cycle), "--realtime", "--speedup", "50",
             "--drop-frac", "0.1", "--delay-frac", "0.1", "--delay-s", "0.05", "--kill-controller-at", "100",
             "--seed", "1")
    assert r.exit_code == 0, r.output
    _, doc = _doc(r)
    src = np.array(doc["trajectory"]["source"])
    assert doc["controller_killed_at_step"] == 100 and doc["controller_lost_at_step"] == 100
    assert (src[100:] == 1).all()  # the fallback drives everything after the kill
    before = src[:100].sum()
    assert 5 <= before <= 40  # ~20 % of 100 steps lost to drops and delays past the 20 ms deadline
    assert doc["deadline_misses"] == before + 1
    kinds = {f["kind"] for f in doc["faults"]}
    assert kinds == {"deadline_miss", "controller_lost"}
    assert doc["result"]["fuel_g"] > 0 and len(doc["trajectory"]["soc_frac"]) == 149
    assert doc["reference"]["quantised"]["identical"] is False


def test_bad_input_clear_errors_and_nothing_written(tmp_path, short_cycle):
    for args, code, msg in (
        (["--strategy", "nonsense"], 2, "unknown strategy"),
        (["--strategy", "ecms:9"], 2, "outside"),
        (["--bus", "tcp:192.168.1.5:4000"], 2, "not loopback"),
        (["--bus", "socketcan:phevcalnope0"], 2, "cannot open CAN channel"),
        (["--drop-frac", "1.5"], 2, "fraction"),
        (["--strategy", "rl-ecms:nope"], 2, "no agent named 'nope'"),
        (["--strategy", "rl-ecms"], 2, "needs an agent"),
        (["--strategy", "onnx:/nonexistent/policy.onnx"], 2, "ONNX policy not found"),
    ):
        r = _sil(tmp_path, "--cycle", str(short_cycle), *args)
        assert r.exit_code == code, (args, r.output)
        assert msg in r.output, (args, r.output)
    assert not (tmp_path / "sil").exists() or not any((tmp_path / "sil").iterdir())


def test_dbc_lacking_a_signal_is_refused(tmp_path, short_cycle):
    from phevcal.sil.dbc import DEFAULT_DBC

    p = tmp_path / "bad.dbc"
    p.write_text("\n".join(ln for ln in DEFAULT_DBC.read_text().splitlines() if "SG_ EquivFactor" not in ln))
    r = _sil(tmp_path, "--cycle", str(short_cycle), "--dbc", str(p))
    assert r.exit_code == 2 and "EquivFactor" in r.output


def test_ecms_optimal_is_evaluates_lambda(tmp_path, short_cycle):
    """ecms:optimal hands the controller phevcal evaluate's offline-optimal constant lambda for the route."""
    from phevcal.evaluate.compare import optimal_constant_lambda
    from phevcal.sil.bench import load_trace
    from phevcal.sil.plants import make_plant

    r = _sil(tmp_path, "--strategy", "ecms:optimal", "--cycle", str(short_cycle), "--bus", "virtual:opt")
    assert r.exit_code == 0, r.output
    _, doc = _doc(r)
    p = make_plant("analytic")
    _, _, v, a, _ = load_trace(str(short_cycle), 1.0)
    cc = p.prepare(v, a)
    lam = optimal_constant_lambda(p.veh, v, a, soc0_frac=0.34, soc_target_frac=0.34, candidates=p.candidates,
                                  grid=cc.grid, cycle_candidates=cc)["lambda"]
    assert doc["strategy"] == f"ecms:{lam!r}"
    sent = np.array(doc["trajectory"]["cmd_value"])
    assert np.ptp(sent) == 0 and abs(sent[0] - lam) <= 0.5e-4 + 1e-12  # sent with the DBC's 1e-4 quantum
    assert doc["reference"]["offline"]["within_tolerance"] is True


def test_hybrid_plant_artifact_over_can(tmp_path, short_cycle):
    """A hybrid plant (physics + residual models) runs in the SIL bench and equals its offline evaluation."""
    from phevcal.plant import save_plant
    from phevcal.residual.estimators import make_estimator
    from phevcal.residual.model import ResidualModel
    from phevcal.vehicles import load_vehicle

    rng = np.random.default_rng(0)
    X = np.stack([2000 + 600 * rng.normal(size=200), 85 + 5 * rng.normal(size=200)], axis=1)
    y = 1e-3 * (X[:, 0] - 2000)
    fuel = ResidualModel(make_estimator("mlp", hidden_layer_sizes=(4,), max_epochs=3),
                         ["eng_speed_rpm", "coolant_temp_c"], 2, "fuel", gated=True, unit="g/s")
    save_plant("silhyb", load_vehicle("paper_phev"), residuals={"fuel": fuel.fit([(X, 0.1 * y, np.ones(200, bool))])})
    r = runner.invoke(app, ["sil", "--plant", "silhyb", "--strategy", "a-ecms", "--cycle", str(short_cycle),
                            "--max-steps", "60", "--bus", "virtual:hyb", "--out", str(tmp_path / "sil"), "--json"])
    assert r.exit_code == 0, r.output
    _, doc = _doc(r)
    assert doc["plant"]["name"] == "silhyb" and doc["cycle"]["steps"] == 60
    assert doc["reference"]["quantised"]["identical"] is True and doc["reference"]["offline"]["within_tolerance"]
