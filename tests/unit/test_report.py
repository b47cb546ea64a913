"""The report: sections filled from the tracking store, plain 'no data yet' otherwise, figures
that decode with content, a file that needs nothing from the network."""

from __future__ import annotations

import io
import json
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from phevcal.cli.main import app
from phevcal.report.build import build_report
from phevcal.report.example import make_example_store


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    root = tmp_path_factory.mktemp("example")
    st, prid = make_example_store(root)
    info = build_report(st, pipeline_run=prid, out_dir=root / "report")
    return root, st, prid, info


def _png_std(data: bytes) -> float:
    import matplotlib.image as mpimg
    img = mpimg.imread(io.BytesIO(data), format="png")
    return float(np.asarray(img)[..., :3].std())


def test_every_section_filled_and_every_figure_has_content(example):
    root, st, prid, info = example
    assert [s["id"] for s in info["sections"]] == ["dataset", "features", "residual", "diagnosis", "learning",
                                                   "tau", "comparison", "operating_points", "disturbance", "sil"]
    assert all(s["filled"] for s in info["sections"]), [s for s in info["sections"] if not s["filled"]]
    assert len(info["figures"]) >= 12
    for f in info["figures"]:
        data = Path(f).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        assert _png_std(data) > 0.02, f        # not a blank image


def test_html_is_self_contained_with_units_and_provenance(example):
    root, st, prid, info = example
    html = Path(info["html"]).read_text()
    assert not re.search(r"""(src|href)\s*=\s*['"]?(https?:)?//""", html)   # nothing fetched from anywhere
    assert html.count("data:image/png;base64,") == len(info["figures"])
    # every PNG beside the HTML is the same image as the embedded one
    import base64
    embedded = re.findall(r"data:image/png;base64,([A-Za-z0-9+/=]+)", html)
    assert sorted(base64.b64decode(e) for e in embedded) == sorted(Path(f).read_bytes() for f in info["figures"])
    for head in ("MAE [g/s]", "SOC-corrected fuel economy [L/100 km]", "distance [km]", "τ [-]",
                 "fuel change [%]", "latency p99 [ms]"):
        assert head in html, head
    # every figure names the data and plant version it came from
    assert "dataset example@v1" in html and "plant example@v2" in html
    # the Table 5 ratios are computed from the records (rb 5.05 vs dp 4.6)
    assert "1.098" in html


def test_missing_stages_are_named_not_hidden(tmp_path, monkeypatch):
    from phevcal.tracking import Store
    monkeypatch.setenv("PHEVCAL_HOME", str(tmp_path))
    st = Store(tmp_path / "phevcal.db")
    prid = st.start_run("pipeline", {"pipeline": "p"}, [])
    st.log_params(prid, {"steps": {"ingest": {"stage": "ingest", "status": "not_available", "run_id": None},
                                   "fit": {"stage": "fit-residual", "status": "failed", "run_id": None}}})
    st.finish_run(prid, "finished")
    info = build_report(st, pipeline_run=prid, out_dir=tmp_path / "r")
    by = {s["id"]: s for s in info["sections"]}
    assert not any(s["filled"] for s in info["sections"])
    assert "'phevcal ingest' is not built yet" in by["dataset"]["missing"]
    assert "failed" in by["residual"]["missing"]
    assert "no 'diagnose' stage" in by["diagnosis"]["missing"]
    assert "No data yet" in Path(info["html"]).read_text()


def test_report_cli_json_and_compare(example, monkeypatch):
    root, st, prid, info = example
    monkeypatch.setenv("PHEVCAL_HOME", str(root))
    monkeypatch.setenv("PHEVCAL_DB", str(root / "phevcal.db"))
    r = CliRunner().invoke(app, ["report", "--pipeline", "example", "--out", str(root / "r2"), "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["pipeline_run"] == prid and doc["sections_filled"] == 10
    assert doc["headline"]["table"].startswith("Table 5")
    assert st.list_runs(stage="report")[0]["id"] == doc["run_id"]        # the report run is recorded
    r = CliRunner().invoke(app, ["report", "--pipeline", "nope"])
    assert r.exit_code != 0 and "no pipeline run of pipeline 'nope'" in r.stderr
    r = CliRunner().invoke(app, ["report", "--compare", f"{prid},{prid}", "--json"])
    assert r.exit_code == 0, r.output
    rows = json.loads(r.stdout)["metrics"]
    assert rows and all(x["diff"] in (0, None) for x in rows)


def test_sil_section_draws_the_latency_histogram_of_recorded_runs(tmp_path):
    from phevcal.tracking import Store
    st = Store(tmp_path / "phevcal.db")
    res = tmp_path / "sil" / "result.json"
    res.parent.mkdir()
    res.write_text(json.dumps({"latency_hist": {"edges_s": [0, 0.001, 0.002, 0.005], "counts": [1700, 90, 10]}}))
    st.record_run("sil", params={"strategy": "rb", "cycle": "wltc"},
                  metrics={"latency_median_ms": 0.4, "latency_p99_ms": 1.9, "latency_max_ms": 4.1,
                           "deadline_misses": 0, "fuel_diff_pct": 0.02},
                  artifacts=[("sil", str(res), "x")])
    prid = st.start_run("pipeline", {"pipeline": "p"}, [])
    st.log_params(prid, {"steps": {}})
    st.finish_run(prid, "finished")
    info = build_report(st, pipeline_run=prid, out_dir=tmp_path / "r")
    sil = next(s for s in info["sections"] if s["id"] == "sil")
    assert sil["filled"] and sil["figures"] == ["sil_latency_run1"]
    assert _png_std(Path(info["figures"][0]).read_bytes()) > 0.02
    assert "latency p99 [ms]" in Path(info["html"]).read_text()


def test_report_of_an_unfinished_pipeline_run_shows_what_finished(example, tmp_path):
    """A pipeline run that recorded no steps (still running, or killed by an older phevcal): its
    finished stage runs are found through their pipeline_run and shown; the rest is marked."""
    import subprocess
    import sys
    root, st, prid, info = example
    ingest = next(r for r in st.list_runs(stage="pipeline:ingest") if r["status"] == "finished")
    p2 = st.start_run("pipeline", {"pipeline": "example-unfinished", "path": "x.toml"}, [])
    rid = st.start_run("pipeline:ingest", {"pipeline": "example", "step": "ingest", "pipeline_run": p2}, [])
    st.log_params(rid, {"result_path": ingest["params"]["result_path"]})
    st.finish_run(rid, "finished")
    ev = st.start_run("pipeline:evaluate", {"pipeline": "example", "step": "evaluate", "pipeline_run": p2}, [])
    out = build_report(st, pipeline_run=p2, out_dir=tmp_path / "r")
    by = {s["id"]: s for s in out["sections"]}
    assert out["run_status"] == "running"                    # this process recorded it and is alive
    assert by["dataset"]["filled"] and not by["comparison"]["filled"]
    assert "still running" in by["comparison"]["missing"]
    assert {s["name"]: s["status"] for s in out["steps"]} == {"ingest": "finished", "evaluate": "running"}
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    with st._tx() as con:
        con.execute("UPDATE runs SET pid=? WHERE id IN (?, ?)", (int(dead), p2, ev))
    out = build_report(st, pipeline_run=p2, out_dir=tmp_path / "r")
    by = {s["id"]: s for s in out["sections"]}
    assert out["run_status"] == "killed" and by["dataset"]["filled"]
    assert "killed before it finished" in by["comparison"]["missing"]
    assert "did not finish: its process was killed" in Path(out["html"]).read_text()


def _eval_run(st, root, name, dp_fuel):
    rp = root / f"{name}.json"
    rp.write_text(json.dumps({"results": [
        {"strategy": "dp", "cycle": "wltc", "seed": None, "corrected_fuel_l_per_100km": dp_fuel, "final_soc_frac": 0.34,
         "fuel_l": 1.2},
        {"strategy": "rb", "cycle": "wltc", "seed": None, "corrected_fuel_l_per_100km": 6.0, "final_soc_frac": 0.33,
         "fuel_l": 1.5}]}))
    return st.record_run("pipeline:evaluate", params={"pipeline": "cmp", "step": "evaluate", "result_path": str(rp)},
                         metrics={"train_wall_s": 12.0 if dp_fuel > 4.8 else 9.0})


def test_compare_report_puts_two_runs_side_by_side_with_units(tmp_path, monkeypatch):
    from phevcal.report.compare import unit_of
    from phevcal.tracking import Store
    monkeypatch.setenv("PHEVCAL_HOME", str(tmp_path))
    monkeypatch.setenv("PHEVCAL_DB", str(tmp_path / "phevcal.db"))
    st = Store(tmp_path / "phevcal.db")
    a, b = _eval_run(st, tmp_path, "a", 5.0), _eval_run(st, tmp_path, "b", 4.5)
    r = CliRunner().invoke(app, ["report", "--compare", f"{a},{b}", "--out", str(tmp_path / "cmp"), "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    rows = {m["metric"]: m for m in doc["metrics"]}
    dp = rows["dp/wltc corrected_fuel_l_per_100km"]
    assert (dp["unit"], dp["a"], dp["b"]) == ("L/100 km", 5.0, 4.5)
    assert dp["diff"] == pytest.approx(-0.5) and dp["diff_pct"] == pytest.approx(-10.0)
    assert rows["rb/wltc corrected_fuel_l_per_100km"]["diff"] == 0
    assert rows["dp/wltc final_soc_frac"]["unit"] == "-" and rows["train_wall_s"]["unit"] == "s"
    html = Path(doc["html"]).read_text()
    assert not re.search(r"""(src|href)\s*=\s*['"]?(https?:)?//""", html)
    assert "<td>dp/wltc corrected_fuel_l_per_100km</td><td>L/100 km</td><td>5.000</td><td>4.500</td>" \
           "<td>-0.500</td><td>-10.000</td>" in html
    assert html.count("data:image/png;base64,") == len(doc["figures"]) == 1
    assert _png_std(Path(doc["figures"][0]).read_bytes()) > 0.02
    assert st.list_runs(stage="report")[0]["id"] == doc["run_id"]
    r = CliRunner().invoke(app, ["report", "--compare", f"{a}", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "two run ids" in r.stderr
    # units carried by the names of the metrics the stages record
    assert unit_of("fit-residual.coolant/lstm/free_run mae [degC]") == "degC"
    assert unit_of("diagnose.fuel/wltc_cold/after/lstm/mae") == "g/s"
    assert unit_of("final_return[seed=0]") == "- (episode return)"
    assert unit_of("engine_starts") == "count" and unit_of("something") == ""
