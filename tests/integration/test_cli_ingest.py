"""`phevcal ingest`, `runs`, `datasets` end to end through the CLI (CliRunner)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from phevcal.cli.main import app
from phevcal.hashing import sha256_file

DATA = Path(__file__).resolve().parents[1] / "data"
MEASURED = DATA / "measured"
FIX = DATA / "ingest"
BAD = FIX / "bad"
D3 = sorted(MEASURED.glob("d3_2018_camry_*.txt"))
runner = CliRunner()
# the ingest command alone in a subprocess (the full app imports every room: slow to start)
INGEST_ONLY = ("import sys, typer; from phevcal.cli.ingest_cmd import command; app = typer.Typer(); "
               "app.command('ingest')(command); app.command('noop')(lambda: None); app(sys.argv[1:])")


@pytest.fixture
def home(tmp_path, monkeypatch):
    monkeypatch.setenv("PHEVCAL_HOME", str(tmp_path / "artifacts"))
    monkeypatch.delenv("PHEVCAL_DB", raising=False)
    return tmp_path / "artifacts"


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def ingest_json(*args):
    r = invoke("ingest", *args, "--json")
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout)


def snapshot(root: Path) -> dict:
    if not root.exists():
        return {}
    return {str(p.relative_to(root)): (sha256_file(p) if p.is_file() else "dir") for p in sorted(root.rglob("*"))}


def test_camry_figures_and_cycles(home):
    m = ingest_json(*D3, "--name", "camry")
    assert m["name"] == "camry" and m["version"] == 1 and len(m["hash"]) == 64
    t = {x["id"].split("_")[3]: x for x in m["tests"]}
    assert set(t) == {"udds", "hwfet", "us06"}
    expect = {"udds": (12.04, 6.09, 1), "hwfet": (33.0, 4.15, 2), "us06": (25.8, 6.99, 2)}
    for cyc, (km, l100, reps) in expect.items():
        rec = t[cyc]
        assert rec["distance_km"] == pytest.approx(km, abs=0.05 if cyc != "udds" else 0.005)
        assert round(rec["fuel_l_per_100km"], 2) == l100
        assert rec["cycle"] == cyc and rec["repetitions"] == reps
        assert rec["fuel_l"] == pytest.approx(rec["fuel_g"] / m["fuel_density_gpl"])
        assert rec["warnings"] == [] and rec["duration_s"] > 1000
        assert rec["source"]["sha256"] == sha256_file(rec["source"]["path"])
    assert m["fuel_density_gpl"] == 745.0
    assert m["channel_units"] == {"time_s": "s", "veh_speed_mps": "m/s", "fuel_rate_gps": "g/s"}
    assert (home / "datasets" / "camry" / "v1" / "manifest.json").is_file()
    # the run, with its dataset artifact and the source files' lineage
    runs = json.loads(invoke("runs", "list", "--json").stdout)["runs"]
    assert [r["stage"] for r in runs] == ["ingest"] and runs[0]["status"] == "finished"
    run = json.loads(invoke("runs", "show", runs[0]["id"], "--json").stdout)
    assert run["artifacts"][0]["kind"] == "dataset" and run["artifacts"][0]["sha256"] == m["hash"]
    assert sorted(x["path"] for x in run["lineage"]) == sorted(str(p) for p in D3)
    assert {x["key"] for x in run["metrics"]} >= {"n_tests", "bytes_in", "seconds"}
    # human output of the listing commands
    assert "camry@v1" in invoke("datasets", "list").stdout
    assert "hwfet" in invoke("datasets", "show", "camry@v1").stdout


def test_reingest_same_hash_new_inputs_new_version(home, tmp_path):
    m1 = ingest_json(*D3, "--name", "camry")
    before = snapshot(home / "datasets")
    m2 = ingest_json(*D3, "--name", "camry")
    assert m2["hash"] == m1["hash"] and m2["version"] == 1 and m2["reused"] is True
    assert snapshot(home / "datasets") == before
    m3 = ingest_json(*D3[:2], "--name", "camry")  # different inputs: a new version, v1 untouched
    assert m3["version"] == 2 and m3["hash"] != m1["hash"]
    m4 = ingest_json(*D3, "--name", "camry", "--rate-hz", 5)  # different params: a new version
    assert m4["version"] == 3 and m4["tests"][0]["n_rows"] == 1574 * 5 + 1
    assert {k: v for k, v in snapshot(home / "datasets").items() if k.startswith("camry/v1")} == before_v1(before)
    ls = json.loads(invoke("datasets", "list", "--json").stdout)["datasets"]
    assert [d["ref"] for d in ls] == ["camry@v1", "camry@v2", "camry@v3"]
    assert len(json.loads(invoke("runs", "list", "--json").stdout)["runs"]) == 4


def before_v1(snap):
    return {k: v for k, v in snap.items() if k.startswith("camry/v1")}


BAD_CASES = {
    "truncated": (BAD / "truncated_udds.txt", [], "truncated"),
    "random_bytes_csv": (BAD / "random_bytes.csv", [], "binary"),
    "unknown_unit": (BAD / "d3_unknown_unit.txt", [], "unknown unit 'furlong/fortnight'"),
    "time_backwards": (BAD / "time_backwards.txt", [], "time goes backwards"),
    "all_nan": (BAD / "all_nan_fuel.txt", [], "all values are NaN"),
    "mdf_missing_required": (BAD / "mdf_no_speed.mf4", ["--mapping", FIX / "mdf_mapping.toml"],
                             "required channels missing: ['veh_speed_mps']"),
    "empty": (BAD / "empty.txt", [], "empty"),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_input_clear_error_and_nothing_changes(home, case):
    path, extra, needle = BAD_CASES[case]
    ingest_json(MEASURED / "d3_2018_camry_udds_61811012.txt", "--name", "camry")  # a store + a dataset exist
    before = snapshot(home)
    r = invoke("ingest", MEASURED / "d3_2018_camry_hwfet_61811013.txt", path, "--name", "camry", *extra)
    assert r.exit_code == 2
    err = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and needle in err[0] and str(path) in err[0] and "fix:" in err[0], r.stderr
    assert snapshot(home) == before


def test_bad_input_on_a_fresh_home_creates_nothing(home):
    r = invoke("ingest", BAD / "time_backwards.txt", "--name", "x")
    assert r.exit_code == 2 and "rows 50-51" in r.stderr
    assert not home.exists()


def test_same_test_id_twice(home, tmp_path):
    other = tmp_path / "elsewhere"
    other.mkdir()
    shutil.copy(D3[0], other / D3[0].name)
    r = invoke("ingest", D3[0], other / D3[0].name, "--name", "camry")
    assert r.exit_code == 2 and "same test id" in r.stderr
    assert not home.exists()


def test_skip_bad_lists_rejected(home):
    m = ingest_json(*D3, BAD / "time_backwards.txt", BAD / "empty.txt", "--name", "camry", "--skip-bad")
    assert len(m["tests"]) == 3
    assert sorted(Path(r["file"]).name for r in m["rejected"]) == ["empty.txt", "time_backwards.txt"]
    assert all(r["problems"] for r in m["rejected"])
    # the same good inputs without the bad ones: the same dataset
    assert ingest_json(*D3, "--name", "camry")["hash"] == m["hash"]


def test_canonical_parquet_and_mdf_and_mapping(home):
    m = ingest_json(FIX / "canonical_udds_10hz.parquet", "--name", "sample", "--for", "fit-residual")
    t = m["tests"][0]
    assert t["n_rows"] == 3001 and t["source"]["resample"]["passthrough"] is True
    assert t["start"]["coolant_temp_c"] == pytest.approx(25.0) and t["start"]["soc_frac"] == pytest.approx(0.6)
    assert t["fuel_l_per_100km"] is not None and "clutch_s1" in t["channels"]
    m = ingest_json(FIX / "mdf_three_rates.mf4", "--name", "mdf", "--mapping", FIX / "mdf_mapping.toml")
    t = m["tests"][0]
    assert t["channels"] == ["time_s", "veh_speed_mps", "eng_speed_rpm", "coolant_temp_c"]
    assert any("3 rates" in w["message"] for w in t["warnings"])
    m = ingest_json(MEASURED / "co2mpas_demo_hybrid_wltp_h.csv", "--name", "co2",
                    "--mapping", FIX / "co2mpas_mapping.toml")
    t = m["tests"][0]
    assert t["cycle"] == "wltc" and t["repetitions"] == 1 and t["fuel_l"] is None
    assert t["start"]["coolant_temp_c"] == pytest.approx(24.75)
    assert "obd_velocities" in t["unmapped_channels"]


def test_for_stage_names_missing_channels(home):
    r = invoke("ingest", *D3, "--name", "camry", "--for", "fit-residual")
    assert r.exit_code == 2 and "coolant_temp_c" in r.stderr and "eng_speed_rpm" in r.stderr
    r = invoke("ingest", *D3, "--name", "camry", "--for", "no-such-stage")
    assert r.exit_code == 2 and "unknown stage" in r.stderr


def test_runs_and_datasets_on_empty_home(home):
    r = invoke("runs", "list", "--json")
    assert r.exit_code == 0 and json.loads(r.stdout)["runs"] == []
    assert invoke("datasets", "list", "--json").exit_code == 0
    r = invoke("runs", "show", "1")
    assert r.exit_code == 2
    r = invoke("datasets", "show", "nothing")
    assert r.exit_code == 2 and "no dataset named 'nothing'" in r.stderr
    assert not home.exists()


def test_db_option(home, tmp_path):
    db = tmp_path / "other.db"
    ingest_json(D3[0], "--name", "c", "--db", db)
    assert db.exists() and not (home / "phevcal.db").exists()
    assert len(json.loads(invoke("runs", "list", "--db", db, "--json").stdout)["runs"]) == 1


def test_interrupted_ingest_is_recorded_and_writes_nothing(home, monkeypatch):
    import phevcal.ingest.core as core

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(core, "_write_parquet", boom)
    r = invoke("ingest", *D3, "--name", "camry")
    assert r.exit_code != 0
    assert not (home / "datasets").exists()
    runs = json.loads(invoke("runs", "list", "--json").stdout)["runs"]
    assert [(x["stage"], x["status"]) for x in runs] == [("ingest", "interrupted")]


def test_two_ingest_processes_same_name(home, tmp_path):
    import os
    import subprocess
    import sys

    env = dict(os.environ, PHEVCAL_HOME=str(home))
    cmds = [[sys.executable, "-c", INGEST_ONLY, "ingest", str(f), "--name", "camry", "--json"] for f in D3[:2]]
    procs = [subprocess.Popen(c, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for c in cmds]
    outs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[1] for o in outs]
    versions = sorted(json.loads(o[0])["version"] for o in outs)
    assert versions == [1, 2]
    assert len(json.loads(invoke("runs", "list", "--json").stdout)["runs"]) == 2


def test_directory_input(home, tmp_path):
    d = tmp_path / "logs"
    d.mkdir()
    for f in D3:
        shutil.copy(f, d / f.name)
    (d / "README.md").write_text("notes, not a log")
    m = ingest_json(d, "--name", "camry")
    assert sorted(t["id"] for t in m["tests"]) == sorted(f.stem for f in D3)
    r = invoke("ingest", tmp_path / "empty_dir_does_not_exist", "--name", "x")
    assert r.exit_code == 2 and "no such file" in r.stderr


def test_two_processes_identical_inputs_make_one_version(home):
    import os
    import subprocess
    import sys

    env = dict(os.environ, PHEVCAL_HOME=str(home))
    cmd = [sys.executable, "-c", INGEST_ONLY, "ingest", str(D3[0]), "--name", "camry", "--json"]
    procs = [subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[1] for o in outs]
    ms = [json.loads(o[0]) for o in outs]
    assert [m["version"] for m in ms] == [1, 1] and ms[0]["hash"] == ms[1]["hash"]
    assert sorted(m["reused"] for m in ms) == [False, True]
    assert [p.name for p in (home / "datasets" / "camry").iterdir() if not p.name.startswith(".")] == ["v1"]


RAW = Path(__file__).resolve().parents[2] / "raw_data"


@pytest.mark.skipif(not (RAW / "manifest.json").exists(), reason="the synth sample logs (raw_data/) are not built")
def test_synth_sample_logs_ingest(home):
    ref = {t["test_id"]: t for t in json.loads((RAW / "manifest.json").read_text())["tests"]}
    pick = {}
    for tid, t in sorted(ref.items()):  # one test per cycle keeps it quick
        pick.setdefault(t["cycle"], tid)
    files = [RAW / ref[tid]["file"] for tid in pick.values()]
    m = ingest_json(*files, "--name", "sample", "--for", "fit-residual")
    assert len(m["tests"]) == len(files)
    for t in m["tests"]:
        r = ref[t["id"]]
        assert t["source"]["sha256"] == r["sha256"]
        assert t["cycle"] == r["cycle"] and t["repetitions"] == 1
        assert t["declared"] == {"cycle": r["cycle"], "split": r["split"]}
        assert t["distance_km"] == pytest.approx(r["distance_km"], abs=0.01)
        assert t["start"]["coolant_temp_c"] == pytest.approx(r["coolant_start_c"], abs=1.0)
        # the synth figure is the true fuel; the log's fuel channel went through the fuel-meter model
        # (lag, noise, wall film), so the two agree only to within a couple of percent
        assert t["fuel_l_per_100km"] == pytest.approx(r["fuel_l_per_100km"], rel=0.02)
        assert not [w for w in t["warnings"] if w["check"] in ("range", "nan", "gap")]
