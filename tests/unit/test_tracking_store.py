"""The sqlite3 tracking store: API, context manager, migrations, two writer processes."""

from __future__ import annotations

import sqlite3
import subprocess
import sys
import textwrap

import pytest

from phevcal.errors import PhevcalError
from phevcal.tracking import SCHEMA_VERSION, Store, open_existing


def test_round_trip(tmp_path):
    st = Store(tmp_path / "t.db")
    rid = st.start_run("ingest", {"rate_hz": 10}, ["phevcal", "ingest", "a.txt"], input_hash="h1")
    st.log_params(rid, {"name": "camry"})
    st.log_metric(rid, "rows", 1404)
    st.log_metric(rid, "loss", 0.5, step=3)
    st.log_artifact(rid, "dataset", "artifacts/datasets/camry/v1", "abc")
    st.add_lineage(rid, artifact_sha256="src1", path="a.txt", kind="source")
    assert st.find_finished("ingest", "h1") is None  # still running
    st.finish_run(rid)
    run = st.get_run(str(rid))
    assert run["status"] == "finished" and run["ended_at"]
    assert run["params"] == {"rate_hz": 10, "name": "camry"}
    assert run["argv"] == ["phevcal", "ingest", "a.txt"]
    assert [(m["key"], m["value"], m["step"]) for m in run["metrics"]] == [("rows", 1404.0, None), ("loss", 0.5, 3)]
    assert run["artifacts"][0]["sha256"] == "abc"
    assert run["lineage"][0]["path"] == "a.txt"
    assert st.find_finished("ingest", "h1")["id"] == rid
    assert st.find_finished("ingest", "other") is None
    assert st.runs_reading("src1") == [rid]
    assert st.schema_version == SCHEMA_VERSION
    # WAL journal mode
    assert st._con.execute("PRAGMA journal_mode").fetchone()[0].lower() == "wal"


def test_context_manager_statuses(tmp_path):
    st = Store(tmp_path / "t.db")
    with st.run("a") as ok:
        pass
    with pytest.raises(RuntimeError):
        with st.run("b") as bad:
            raise RuntimeError("boom")
    with pytest.raises(KeyboardInterrupt):
        with st.run("c") as intr:
            raise KeyboardInterrupt
    assert st.get_run(ok)["status"] == "finished"
    assert st.get_run(bad)["status"] == "failed" and "boom" in st.get_run(bad)["error"]
    assert st.get_run(intr)["status"] == "interrupted"
    assert [r["id"] for r in st.list_runs()] == [intr, bad, ok]
    assert [r["id"] for r in st.list_runs(status="failed")] == [bad]


def test_unknown_run_and_bad_status(tmp_path):
    st = Store(tmp_path / "t.db")
    with pytest.raises(PhevcalError, match="no run 7"):
        st.get_run(7)
    with pytest.raises(PhevcalError, match="not a run id"):
        st.get_run("abc")
    rid = st.start_run("x")
    with pytest.raises(ValueError):
        st.finish_run(rid, "done")


def test_default_path_from_env(tmp_path, monkeypatch):
    monkeypatch.setenv("PHEVCAL_DB", str(tmp_path / "env.db"))
    assert open_existing() is None
    Store().start_run("x")
    assert (tmp_path / "env.db").exists()
    assert len(open_existing().list_runs()) == 1


def test_newer_schema_refused_and_not_a_db(tmp_path):
    p = tmp_path / "t.db"
    Store(p).close()
    con = sqlite3.connect(p)
    con.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    con.close()
    with pytest.raises(PhevcalError, match="newer"):
        Store(p)
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"not sqlite at all" * 100)
    with pytest.raises(PhevcalError, match="not a phevcal tracking store"):
        Store(junk)


def test_migration_from_older_version_keeps_data(tmp_path, monkeypatch):
    import phevcal.tracking.store as mod
    p = tmp_path / "t.db"
    rid = Store(p).start_run("old")
    monkeypatch.setattr(mod, "MIGRATIONS", mod.MIGRATIONS + ["CREATE TABLE extra (x INTEGER)"])
    monkeypatch.setattr(mod, "SCHEMA_VERSION", len(mod.MIGRATIONS))
    st = Store(p)
    assert st.schema_version == SCHEMA_VERSION + 1
    assert st.get_run(rid)["stage"] == "old"
    st._con.execute("SELECT * FROM extra")


def test_two_writer_processes(tmp_path):
    db = tmp_path / "t.db"
    script = textwrap.dedent(f"""
        import sys
        from phevcal.tracking import Store
        st = Store({str(db)!r})
        tag = sys.argv[1]
        for i in range(60):
            rid = st.start_run("w" + tag, {{"i": i}})
            st.log_metric(rid, "i", i)
            st.log_artifact(rid, "x", f"{{tag}}/{{i}}", None)
            st.finish_run(rid)
    """)
    procs = [subprocess.Popen([sys.executable, "-c", script, t], stderr=subprocess.PIPE) for t in "ab"]
    errs = [p.communicate(timeout=120)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], errs
    st = Store(db)
    runs = st.list_runs()
    assert len(runs) == 120 and len({r["id"] for r in runs}) == 120
    assert all(r["status"] == "finished" for r in runs)
    assert len(st.list_runs(stage="wa")) == 60 and len(st.list_runs(stage="wb")) == 60
    n = st._con.execute("SELECT COUNT(*) FROM metrics").fetchone()[0]
    assert n == 120


def test_record_run_is_one_transaction(tmp_path):
    st = Store(tmp_path / "t.db")
    rid = st.record_run("ingest", params={"a": 1}, metrics={"rows": 5, "nan": float("nan")},
                        artifacts=[("dataset", "p", "h")], lineage=[("s", "f.txt", "source")])
    run = st.get_run(rid)
    assert run["status"] == "finished"
    assert {m["key"]: m["value"] for m in run["metrics"]} == {"rows": 5.0, "nan": None}
    with pytest.raises(ValueError):  # a bad row rolls the whole run back
        st.record_run("ingest", artifacts=[("dataset",)])
    assert len(st.list_runs()) == 1
