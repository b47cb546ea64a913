"""The caching pipeline runner, driven by small ``uses = "python"`` steps (phevcal.pipeline.selftest)."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import pytest

from phevcal.errors import PhevcalError
from phevcal.pipeline.runner import Runner
from phevcal.pipeline.spec import load_pipeline
from phevcal.tracking import Store


@pytest.fixture()
def home(tmp_path, monkeypatch):
    monkeypatch.setenv("PHEVCAL_HOME", str(tmp_path / "art"))
    monkeypatch.delenv("PHEVCAL_DB", raising=False)
    return tmp_path


def write_pipeline(home: Path, b_value=2, c_function="write_value", extra_c="", name="t") -> Path:
    text = f"""
    [pipeline]
    name = "{name}"

    [[stage]]
    name = "a"
    uses = "python"
    [stage.params]
    function = "phevcal.pipeline.selftest:write_value"
    tag = "a"
    value = 1
    kind = "dataset"

    [[stage]]
    name = "b"
    uses = "python"
    needs = ["a"]
    [stage.params]
    function = "phevcal.pipeline.selftest:write_value"
    tag = "b"
    value = {b_value}
    kind = "plant"

    [[stage]]
    name = "c"
    uses = "python"
    needs = ["b"]
    [stage.params]
    function = "phevcal.pipeline.selftest:{c_function}"
    tag = "c"
    value = 10
    kind = "agents"
    {extra_c}
    """
    p = home / f"{name}.toml"
    p.write_text(textwrap.dedent(text))
    return p


def calls(home: Path) -> list[str]:
    f = home / "art" / "selftest" / "calls.log"
    return f.read_text().split() if f.exists() else []


def run(path, **kw):
    st = Store()
    return Runner(load_pipeline(path), st, argv=["test"], **kw).run(), st


def by_name(summary):
    return {s["name"]: s for s in summary["steps"]}


def test_first_run_runs_everything_second_run_nothing(home):
    p = write_pipeline(home)
    s1, st = run(p)
    assert s1["status"] == "finished" and s1["ran"] == ["a", "b", "c"]
    assert calls(home) == ["a", "b", "c"]
    # values flow downstream through the artifacts: c = 10 + (2 + 1)
    assert by_name(s1)["c"]["metrics"]["value"] == 13.0
    s2, _ = run(p)
    assert s2["ran"] == [] and s2["nothing_to_do"] and s2["cached"] == ["a", "b", "c"]
    assert calls(home) == ["a", "b", "c"]           # nothing executed again
    # the store holds both pipeline runs and one finished run per step, with lineage and result
    pipes = st.list_runs(stage="pipeline")
    assert [r["status"] for r in pipes] == ["finished", "finished"]
    c_run = st.get_run(by_name(s1)["c"]["run_id"])
    assert c_run["status"] == "finished"
    assert {a["kind"] for a in c_run["artifacts"]} >= {"stage-result", "agents"}
    assert [ln["kind"] for ln in c_run["lineage"]] == ["plant"]
    res = json.loads(Path(c_run["params"]["result_path"]).read_text())
    assert res["value"] == 13.0


def test_changed_param_reruns_that_stage_and_downstream_and_dry_run_says_why(home):
    p = write_pipeline(home)
    run(p)
    p2 = write_pipeline(home, b_value=5)
    plan = {x.name: x for x in Runner(load_pipeline(p2), Store()).plan()}
    assert plan["a"].action == "skip"
    assert plan["b"].action == "run" and "value 2 -> 5" in plan["b"].reason
    assert plan["c"].action == "run" and "upstream b will run" in plan["c"].reason
    assert calls(home) == ["a", "b", "c"]           # the dry run executed nothing
    s, _ = run(p2)
    assert s["ran"] == ["b", "c"] and s["cached"] == ["a"]
    assert by_name(s)["c"]["metrics"]["value"] == 16.0


def test_force_reruns_one_stage_and_downstream_stays_cached_when_its_output_is_identical(home):
    p = write_pipeline(home)
    run(p)
    s, _ = run(p, force=["b"])
    assert by_name(s)["b"]["status"] == "finished" and by_name(s)["b"]["reason"] == "forced (--force)"
    # b wrote the same content -> same hash -> c is unchanged (content addressing, as dvc)
    assert by_name(s)["c"]["status"] == "cached"
    assert calls(home) == ["a", "b", "c", "b"]


def test_only_runs_one_stage_on_recorded_upstream(home):
    p = write_pipeline(home)
    with pytest.raises(PhevcalError, match="no stage 'zz'"):
        Runner(load_pipeline(p), Store(), only=["zz"])
    s, _ = run(p, only=["b"])                     # a never ran: b is blocked, nothing runs
    assert by_name(s)["b"]["status"] == "blocked" and calls(home) == []
    assert s["status"] == "blocked" and by_name(s)["b"]["blocked_by"] == ["a"] and not s["nothing_to_do"]
    run(p, only=["a"])
    s, _ = run(p, only=["b"])
    assert s["ran"] == ["b"] and by_name(s)["c"]["status"] == "excluded"
    assert calls(home) == ["a", "b"]


def test_failing_stage_stops_the_run_and_leaves_earlier_artifacts(home):
    p = write_pipeline(home, c_function="fail", extra_c='message = "boom: bad input"')
    s, st = run(p)
    assert s["status"] == "failed" and "boom: bad input" in s["error"]
    b_art = Path(by_name(s)["b"]["outputs"]["plant"]["path"])
    assert b_art.exists() and json.loads(b_art.read_text())["value"] == 3.0
    c = st.get_run(by_name(s)["c"]["run_id"])
    assert c["status"] == "failed" and "boom" in c["error"]
    assert st.list_runs(stage="pipeline")[0]["status"] == "failed"
    # fixing the stage: only c runs now
    p = write_pipeline(home)
    s, _ = run(p)
    assert s["ran"] == ["c"] and s["status"] == "finished"


def test_ctrl_c_marks_run_interrupted_and_rerun_resumes(home):
    p = write_pipeline(home, c_function="interrupt")
    st = Store()
    with pytest.raises(KeyboardInterrupt):
        Runner(load_pipeline(p), st).run()
    pipe = st.list_runs(stage="pipeline")[0]
    assert pipe["status"] == "interrupted"
    assert pipe["params"]["steps"]["c"]["status"] == "interrupted"
    assert st.list_runs(stage="pipeline:python", status="running") == []    # store consistent
    s, _ = run(write_pipeline(home))
    assert s["ran"] == ["c"] and s["cached"] == ["a", "b"]                # resumed


def test_missing_artifact_is_rebuilt(home):
    p = write_pipeline(home)
    s, _ = run(p)
    Path(by_name(s)["b"]["outputs"]["plant"]["path"]).unlink()
    plan = {x.name: x for x in Runner(load_pipeline(p), Store()).plan()}
    assert plan["b"].action == "run" and "artifacts are gone" in plan["b"].reason
    s, _ = run(p)
    assert "b" in s["ran"]


def test_stage_not_built_is_reported_and_downstream_blocked(home, monkeypatch):
    from phevcal.pipeline import stages
    monkeypatch.setattr(stages.Stage, "unavailable", lambda self: f"'phevcal {self.command}' is not built yet")
    p = home / "nb.toml"
    p.write_text(textwrap.dedent("""
        [pipeline]
        name = "nb"
        [[stage]]
        name = "fit"
        uses = "fit-residual"
        [stage.params]
        model = "lstm"
        [[stage]]
        name = "diag"
        uses = "diagnose"
        needs = ["fit"]
    """))
    s, _ = run(p)
    assert by_name(s)["fit"]["status"] == "not_available"
    assert "not built" in by_name(s)["fit"]["reason"]
    assert by_name(s)["diag"]["status"] in ("not_available", "blocked")
    assert s["not_available"] and not s["complete"]


def test_bad_pipeline_files_name_the_problem(home):
    bad = home / "bad.toml"
    bad.write_text('[pipeline]\nname = "x"\n[[stage]]\nname = "a"\nuses = "nope"\n')
    with pytest.raises(PhevcalError, match="unknown stage type 'nope'"):
        load_pipeline(bad)
    bad.write_text('[pipeline]\nname = "x"\n[[stage]]\nname = "a"\nuses = "python"\nneeds = ["b"]\n')
    with pytest.raises(PhevcalError, match="not an earlier stage"):
        load_pipeline(bad)
    bad.write_text('[pipeline\n')
    with pytest.raises(PhevcalError, match="not valid TOML"):
        load_pipeline(bad)


def test_fan_out_same_results_serial_and_process_pool(home):
    from phevcal.pipeline.executors import LocalExecutor, SerialExecutor
    p = home / "fan.toml"
    p.write_text(textwrap.dedent("""
        [pipeline]
        name = "fan"
        [[stage]]
        name = "fit"
        uses = "python"
        [stage.params]
        function = "phevcal.pipeline.selftest:fit_seeded"
        fan_out = { seed = [0, 1, 2] }
    """))
    s1, _ = run(p, executor=SerialExecutor())
    s2, st = run(p, force=["fit"], executor=LocalExecutor(workers=2))
    r1 = json.loads(Path(st.get_run(by_name(s1)["fit"]["run_id"])["params"]["result_path"]).read_text())
    r2 = json.loads(Path(st.get_run(by_name(s2)["fit"]["run_id"])["params"]["result_path"]).read_text())
    coef1 = [x["result"]["coef"] for x in r1["fan_out"]]
    coef2 = [x["result"]["coef"] for x in r2["fan_out"]]
    assert coef1 == coef2 and len({tuple(c) for c in coef1}) == 3      # per seed, same on both
    import os
    pids = {x["where"]["pid"] for x in r2["fan_out"]}
    assert os.getpid() not in pids                                     # ran in pool processes
    assert set(by_name(s2)["fit"]["metrics"]) == {f"test_mae[seed={i}]" for i in range(3)}
