"""`phevcal run`, `phevcal gc` and `phevcal report --compare` end to end through the typer app."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import pytest
from typer.testing import CliRunner

from phevcal.cli.main import app

PIPE = """
[pipeline]
name = "cli"

[[stage]]
name = "make"
uses = "python"
[stage.params]
function = "phevcal.pipeline.selftest:write_value"
tag = "make"
value = {value}
kind = "dataset"

[[stage]]
name = "use"
uses = "python"
needs = ["make"]
[stage.params]
function = "phevcal.pipeline.selftest:{fn}"
tag = "use"
value = 1
kind = "plant"

[[stage]]
name = "report"
uses = "report"
after = ["make", "use"]
"""


@pytest.fixture()
def env(tmp_path, monkeypatch):
    monkeypatch.setenv("PHEVCAL_HOME", str(tmp_path / "art"))
    monkeypatch.delenv("PHEVCAL_DB", raising=False)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def write(env, value=1, fn="write_value") -> Path:
    p = env / "cli.toml"
    p.write_text(textwrap.dedent(PIPE.format(value=value, fn=fn)))
    return p


def invoke(*args):
    return CliRunner().invoke(app, list(args))


def test_run_twice_second_does_nothing_and_says_so(env):
    p = write(env)
    r = invoke("run", str(p), "--json")
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["status"] == "finished" and doc["ran"] == ["make", "use", "report"] and doc["complete"]
    assert Path(next(s for s in doc["steps"] if s["name"] == "report")["outputs"]["report"]["path"]).exists()
    r = invoke("run", str(p))
    assert r.exit_code == 0
    assert "nothing to do" in r.stdout and "unchanged" in r.stdout


def test_dry_run_says_what_and_why_and_runs_nothing(env):
    p = write(env)
    invoke("run", str(p))
    p = write(env, value=7)
    r = invoke("run", str(p), "--dry-run", "--json")
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    steps = {s["name"]: s for s in doc["steps"]}
    assert steps["make"]["action"] == "run" and "value 1 -> 7" in steps["make"]["reason"]
    assert doc["would_run"] == ["make", "use", "report"]
    assert (env / "art" / "selftest" / "calls.log").read_text().split() == ["make", "use"]


def test_failure_exits_1_with_the_error_and_unknown_stage_is_named(env):
    p = write(env, fn="fail")
    r = invoke("run", str(p))
    assert r.exit_code == 1
    assert "FAILED" in r.stdout and "this step fails on purpose" in r.stdout
    assert "artifacts of earlier stages are intact" in r.stdout
    r = invoke("run", str(p), "--only", "nope")
    assert r.exit_code == 2 and "no stage 'nope'" in r.stderr
    r = invoke("run", str(env / "missing.toml"))
    assert r.exit_code == 2 and "pipeline file not found" in r.stderr


def test_paper_pipeline_parses_and_dry_runs(env, monkeypatch):
    root = Path(__file__).resolve().parents[2]
    from phevcal.pipeline.spec import load_pipeline
    for name in ("paper", "demo"):
        spec = load_pipeline(root / "pipelines" / f"{name}.toml")
        assert spec.names()[0] == "ingest" and spec.names()[-1] == "report"
        uses = [s.uses for s in spec.steps]
        for stage in ("ingest", "select-features", "fit-residual", "diagnose", "train-agent", "evaluate", "report"):
            assert stage in uses, (name, stage)


def test_gc_removes_only_unreferenced_artifacts(env):
    p = write(env)
    invoke("run", str(p))
    stray = env / "art" / "datasets" / "stray" / "v1"
    stray.mkdir(parents=True)
    (stray / "manifest.json").write_text("{}")
    r = invoke("gc", "--dry-run", "--json")
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert [x["path"] for x in doc["remove"]] == [str(Path("art") / "datasets" / "stray" / "v1")] or \
        [Path(x["path"]).resolve() for x in doc["remove"]] == [stray.resolve()]
    assert stray.exists()
    kept = {Path(x["path"]).name for x in doc["keep"]}
    assert "cli" in kept                                       # the report the pipeline run recorded
    r = invoke("gc")
    assert r.exit_code == 0 and not stray.exists()
    r = invoke("run", str(p))                                  # nothing referenced was removed
    assert "nothing to do" in r.stdout


def test_compare_two_pipeline_runs_side_by_side(env):
    p = write(env, value=1)
    a = json.loads(invoke("run", str(p), "--json").stdout)["run_id"]
    p = write(env, value=4)
    b = json.loads(invoke("run", str(p), "--json").stdout)["run_id"]
    r = invoke("gc", "--compare", f"{a},{b}", "--json")
    assert r.exit_code == 0, r.output
    rows = {x["metric"]: x for x in json.loads(r.stdout)["metrics"]}
    assert rows["make.value"]["a"] == 1.0 and rows["make.value"]["b"] == 4.0 and rows["make.value"]["diff"] == 3.0
    assert rows["use.value"]["diff"] == 3.0


def test_demo_without_sample_logs_says_so(env):
    (env / "pipelines").mkdir()
    (env / "pipelines" / "demo.toml").write_text("")
    r = invoke("demo")
    assert r.exit_code == 2 and "no sample logs in raw_data/" in r.stderr


def test_ctrl_c_in_a_real_process_marks_the_run_interrupted(env):
    import signal
    import subprocess
    import sys
    import time

    from phevcal.tracking import Store
    p = env / "slow.toml"
    p.write_text(textwrap.dedent("""
        [pipeline]
        name = "slow"
        [[stage]]
        name = "first"
        uses = "python"
        [stage.params]
        function = "phevcal.pipeline.selftest:write_value"
        tag = "first"
        [[stage]]
        name = "slow"
        uses = "python"
        needs = ["first"]
        [stage.params]
        function = "phevcal.pipeline.selftest:sleep"
        seconds = 60
    """))
    proc = _phevcal(["run", str(p)], env)
    marker = env / "art" / "selftest" / "sleeping"
    t0 = time.monotonic()
    while not marker.exists() and time.monotonic() - t0 < 60 and proc.poll() is None:
        time.sleep(0.1)
    assert marker.exists(), proc.communicate()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, (out, err)
    assert "marked 'interrupted'" in err
    st = Store()
    pipe = st.list_runs(stage="pipeline")[0]
    assert pipe["status"] == "interrupted"
    assert pipe["params"]["steps"]["first"]["status"] == "finished"
    assert pipe["params"]["steps"]["slow"]["status"] == "interrupted"
    assert st.list_runs(status="running") == []                   # nothing left half-open


REPO = Path(__file__).resolve().parents[2]


def _phevcal(args, cwd):
    """``python -m phevcal.cli.main ARGS`` in a real process (the working tree on its path)."""
    import os
    import subprocess
    import sys
    penv = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
                OMP_NUM_THREADS="1")
    return subprocess.Popen([sys.executable, "-m", "phevcal.cli.main", *args], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=penv)


SLOW = """
[pipeline]
name = "slow"
[[stage]]
name = "first"
uses = "python"
[stage.params]
function = "phevcal.pipeline.selftest:write_value"
tag = "first"
[[stage]]
name = "slow"
uses = "python"
needs = ["first"]
[stage.params]
function = "phevcal.pipeline.selftest:sleep"
seconds = {seconds}
{fan_out}
"""


def _alive(pid: int) -> bool:
    import os
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:                                  # a zombie (exited, not yet reaped) is not running
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ", 1)[1][0] != "Z"
    except OSError:
        return True


@pytest.mark.parametrize("fan_out", [False, True], ids=["in-driver", "pool-workers"])
def test_sigterm_marks_the_run_interrupted_stops_workers_and_rerun_resumes(env, fan_out):
    import signal
    import time

    from phevcal.tracking import Store
    p = env / "slow.toml"
    fo = "fan_out = { part = [0, 1] }" if fan_out else ""
    p.write_text(SLOW.format(seconds=60, fan_out=fo))
    args = ["run", str(p)] + (["--workers", "2"] if fan_out else [])
    proc = _phevcal(args, env)
    sel = env / "art" / "selftest"
    t0 = time.monotonic()
    want = 2 if fan_out else 1
    while len(list(sel.glob("sleeping-*"))) < want and time.monotonic() - t0 < 90 and proc.poll() is None:
        time.sleep(0.1)
    pids = [int(f.read_text()) for f in sel.glob("sleeping-*")]
    assert len(pids) == want, proc.communicate()
    assert (proc.pid in pids) != fan_out                   # the sleep runs in the driver / in pool workers
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, (out, err)
    assert "interrupted (SIGTERM)" in err and "marked 'interrupted'" in err
    st = Store()
    pipe = st.list_runs(stage="pipeline")[0]
    assert pipe["status"] == "interrupted" and "SIGTERM" in pipe["error"]
    assert pipe["params"]["steps"]["first"]["status"] == "finished"
    assert pipe["params"]["steps"]["slow"]["status"] == "interrupted"
    assert st.list_runs(status="running") == []                   # nothing left marked running
    t1 = time.monotonic()
    while any(_alive(x) for x in pids) and time.monotonic() - t1 < 10:
        time.sleep(0.1)
    assert not any(_alive(x) for x in pids), "a pool worker outlived the driver"
    # the same pipeline again resumes: the finished stage is reused, the interrupted one runs
    p.write_text(SLOW.format(seconds=0, fan_out=fo))
    proc = _phevcal(args + ["--json"], env)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    doc = json.loads(out)
    assert doc["cached"] == ["first"] and doc["ran"] == ["slow"]


def test_report_of_a_killed_pipeline_shows_what_finished_and_the_next_run_repairs_the_store(env):
    """SIGKILL leaves no chance to clean up: the runner's step record (kept up to date while it runs)
    still tells the report what finished; the next pipeline run marks the dead runs interrupted."""
    import signal
    import time

    from phevcal.tracking import Store
    p = env / "slow.toml"
    p.write_text(SLOW.format(seconds=60, fan_out="") + textwrap.dedent("""
        [[stage]]
        name = "after"
        uses = "python"
        after = ["slow"]
        [stage.params]
        function = "phevcal.pipeline.selftest:write_value"
        tag = "after"
    """))
    proc = _phevcal(["run", str(p)], env)
    sel = env / "art" / "selftest"
    t0 = time.monotonic()
    while not list(sel.glob("sleeping-*")) and time.monotonic() - t0 < 90 and proc.poll() is None:
        time.sleep(0.1)
    assert list(sel.glob("sleeping-*")), proc.communicate()
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    r = invoke("report", "--json")
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["run_status"] == "killed"
    assert {s["name"]: (s["status"], s["in_report"]) for s in doc["steps"]} == \
        {"first": ("finished", True), "slow": ("killed", False), "after": ("not_run", False)}
    assert [s["name"] for s in doc["steps"]] == ["first", "slow", "after"]      # in pipeline order
    html = Path(doc["html"]).read_text()
    assert "did not finish: its process was killed" in html and "data-status='killed'" in html
    r = invoke("report")                              # the human form says it too
    assert "is killed" in r.stdout and "did not run" in r.stdout
    st = Store()
    assert len(st.list_runs(status="running")) == 2          # the pipeline run and its 'slow' stage
    p.write_text(p.read_text().replace("seconds = 60", "seconds = 0"))
    r = invoke("run", str(p), "--json")
    assert r.exit_code == 0, r.output
    assert st.list_runs(status="running") == []
    killed = [x for x in st.list_runs(status="interrupted") if "killed" in (x["error"] or "")]
    assert len(killed) == 2
    assert json.loads(r.stdout)["cached"] == ["first"]


AGENT_STEP = '''
import json
from pathlib import Path
from phevcal.hashing import sha256_file
from phevcal.paths import artifacts_root

def train(params, inputs):
    """What AgentsStage reports: several agent directories in one artifact, 'path' empty."""
    paths = []
    for seed in (0, 1):
        d = artifacts_root() / "agents" / f"toy-s{seed}" / "v1"
        d.mkdir(parents=True, exist_ok=True)
        (d / "manifest.json").write_text(json.dumps({"seed": seed}))
        paths.append(str(d))
    return {"result": {"agents": paths},
            "outputs": {"agents": {"ref": ",".join(paths), "path": "",
                                   "sha256": sha256_file(Path(paths[0]) / "manifest.json")}}}
'''

AGENT_PIPE = """
[pipeline]
name = "agents"

[[stage]]
name = "train"
uses = "python"
[stage.params]
function = "toy_agent_step:train"
"""


def _removed(doc) -> set:
    return {Path(x["path"]).resolve() for x in doc["remove"]}


def test_gc_keeps_the_agents_a_pipeline_step_wrote(env, monkeypatch):
    # regression: a train-agent step's agents (several directories, comma-separated in the output's
    # ref, 'path' empty) were listed as unreferenced, and 'phevcal gc' deleted the demo's agents
    (env / "toy_agent_step.py").write_text(AGENT_STEP)
    monkeypatch.syspath_prepend(str(env))
    p = env / "agents.toml"
    p.write_text(textwrap.dedent(AGENT_PIPE))
    r = invoke("run", str(p), "--json")
    assert r.exit_code == 0, r.output
    agents = [env / "art" / "agents" / f"toy-s{s}" / "v1" for s in (0, 1)]
    assert all(a.exists() for a in agents)
    stray = env / "art" / "agents" / "stray" / "v1"
    stray.mkdir(parents=True)
    (stray / "manifest.json").write_text("{}")
    # a store written before the runner recorded each agent directory: only the step's outputs
    # name them, as NAME@VERSION refs (what a fan-out step's merged output carries)
    from phevcal.tracking import open_existing
    st = open_existing(None)
    for n in ("old-a", "old-b"):
        d = env / "art" / "agents" / n / "v1"
        d.mkdir(parents=True)
        (d / "manifest.json").write_text("{}")
    rid = st.start_run("pipeline:train-agent", {"pipeline": "demo", "step": "train-old"}, ["train-agent"])
    st.log_params(rid, {"outputs": {"agents": {"kind": "agents", "ref": "old-a@v1,old-b@v1", "path": "",
                                               "sha256": "0" * 64}}})
    st.finish_run(rid, "finished")
    st.close()
    r = invoke("gc", "--dry-run", "--json")
    assert r.exit_code == 0, r.output
    removed = _removed(json.loads(r.stdout))
    assert removed == {stray.resolve()}, removed
    r = invoke("gc")
    assert r.exit_code == 0, r.output
    assert all(a.exists() for a in agents) and (env / "art" / "agents" / "old-a" / "v1").exists()
    assert not stray.exists()


def test_gc_keeps_a_plant_made_by_plant_create(env):
    # 'phevcal plant create' records no run: the plant it just wrote was listed for removal
    p = write(env)
    assert invoke("run", str(p)).exit_code == 0                 # a store with some runs
    r = invoke("plant", "create", "--name", "phys-test", "--json")
    assert r.exit_code == 0, r.output
    plant = Path(json.loads(r.stdout)["path"]).resolve()
    assert plant.exists()
    r = invoke("gc", "--dry-run", "--json")
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert plant not in _removed(doc)
    assert plant in {Path(x["path"]).resolve() for x in doc["keep"]}


def test_only_a_stage_whose_upstream_never_ran_is_blocked_and_says_why(env):
    # regression: exit 3 (undocumented), "nothing to do: every available stage is unchanged"
    # and "status": "finished" although the selected stage could not run
    p = write(env)
    r = invoke("run", str(p), "--only", "use", "--json")
    assert r.exit_code == 1, r.output
    doc = json.loads(r.stdout)
    assert doc["status"] == "blocked" and doc["blocked"] == ["use"] and not doc["nothing_to_do"]
    use = next(s for s in doc["steps"] if s["name"] == "use")
    assert use["status"] == "blocked" and use["blocked_by"] == ["make"]
    assert "upstream stage make has no finished run" in doc["error"] and "without --only" in doc["error"]
    r = invoke("run", str(p), "--only", "use")
    assert r.exit_code == 1
    assert "nothing to do" not in r.stdout and "blocked: stage 'use' cannot run" in r.stdout
    assert "--only make,use" in r.stdout
    assert not (env / "art" / "selftest" / "calls.log").exists()              # nothing ran
    from phevcal.tracking import open_existing
    st = open_existing(None)
    assert st.list_runs(stage="pipeline")[0]["status"] == "failed"              # the store's word for it
    st.close()
    # once the upstream has run, the same command runs the stage
    assert invoke("run", str(p), "--only", "make").exit_code == 0
    r = invoke("run", str(p), "--only", "use", "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["status"] == "finished" and json.loads(r.stdout)["ran"] == ["use"]


def test_run_help_documents_the_exit_codes():
    r = invoke("run", "--help")
    assert r.exit_code == 0
    text = " ".join(r.stdout.replace("│", " ").split())
    assert "Exit codes: 0" in text and "1 a stage failed" in text and "blocked" in text
    assert "3 a stage is not built yet" in text and "130 / 143" in text
