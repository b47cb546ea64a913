"""phevcal sil with an RL-ECMS agent: from its artifact and from its ONNX export; another plant refused."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from phevcal.cli.main import app

torch = pytest.importorskip("torch")
torch.set_num_threads(1)
runner = CliRunner()


@pytest.fixture
def home(tmp_path, monkeypatch):
    monkeypatch.setenv("PHEVCAL_HOME", str(tmp_path / "home"))
    monkeypatch.delenv("PHEVCAL_DB", raising=False)
    return tmp_path / "home"


@pytest.fixture
def agent(tmp_path, home):
    """A small RL-ECMS agent on the quasi-static plant (1 short episode: untrained, but a real policy)."""
    from phevcal import refs
    from phevcal.cycles import load_cycle
    from phevcal.env.agents import TrainConfig, save_agent, train
    from phevcal.sil.plants import plant_handle

    c = load_cycle("us06")
    cyc = tmp_path / "us06_120.csv"
    cyc.write_text("time_s,speed_mps\n" + "".join(f"{t:g},{v:.4f}\n" for t, v in zip(c.time_s[:120], c.speed_mps[:120])))
    h = plant_handle("quasi-static")
    cfg = TrainConfig(strategy="rl-ecms", cycle=str(cyc), episodes=1, buffer_size=500, net_arch=[32, 32])
    save_agent(train(cfg, h, work_dir=tmp_path / "work"), cfg, h, refs.kind_root("agents") / "qs_agent" / "v1")
    return str(cyc)


def _run(tmp_path, *args):
    r = runner.invoke(app, ["sil", "--out", str(tmp_path / "sil"), "--json", *args])
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    return json.loads((Path(s["run_dir"]) / "result.json").read_text())


def test_rl_ecms_agent_and_its_onnx_over_can(tmp_path, agent):
    a = _run(tmp_path, "--plant", "quasi-static", "--strategy", "rl-ecms:qs_agent", "--cycle", agent)
    assert a["preview"] == {"windows": 4, "window_s": 30.0}  # V_FX of Eq. (24), asked for over CAN
    assert a["deadline_misses"] == 0 and a["reference"]["quantised"]["identical"] is True
    assert a["reference"]["offline"]["within_tolerance"] is True  # vs phevcal evaluate's run_agent
    lam = a["trajectory"]["cmd_value"]
    assert 0.5 <= min(lam) and max(lam) <= 2.0 and max(lam) - min(lam) > 1e-3  # the policy acts on its inputs

    r = runner.invoke(app, ["export", "--plant", "quasi-static", "--format", "onnx", "--out", str(tmp_path / "onnx"),
                            "--json"])
    assert r.exit_code == 0, r.output
    onnx_file = tmp_path / "onnx" / "policy_qs_agent_v1.onnx"
    b = _run(tmp_path, "--plant", "quasi-static", "--strategy", f"onnx:{onnx_file}", "--cycle", agent,
             "--no-reference")
    assert b["deadline_misses"] == 0
    # the deployed (ONNX) policy drives the same run as the agent artifact, within float32 rounding of lambda
    assert abs(b["result"]["corrected_fuel_l_per_100km"] - a["result"]["corrected_fuel_l_per_100km"]) <= \
        5e-3 * a["result"]["corrected_fuel_l_per_100km"]

    r = runner.invoke(app, ["sil", "--plant", "physics", "--strategy", "rl-ecms:qs_agent", "--cycle", agent,
                            "--out", str(tmp_path / "sil2")])
    assert r.exit_code == 2 and "trained on plant" in r.output and not (tmp_path / "sil2").exists()
