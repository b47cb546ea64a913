"""What a report is built from: the tracking store and the artifacts its runs point at -- nothing else.

A report is about one pipeline run (``phevcal run`` / ``phevcal demo``): its params list every step
with the run id that holds the step's outputs (a fresh run or the finished run it reused). For
each step we load that run (params, metrics, artifacts, lineage) and its JSON document
(``result_path``, an artifact of kind ``stage-result``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from phevcal.errors import PhevcalError


@dataclass
class StepData:
    name: str
    stage: str
    status: str | None
    run_id: int | None
    run: dict | None = None
    result: dict | None = None

    @property
    def ok(self) -> bool:
        return self.result is not None

    def inputs(self) -> list[dict]:
        return list((self.run or {}).get("lineage") or [])

    def outputs(self) -> dict:
        return dict(((self.run or {}).get("params") or {}).get("outputs") or {})

    def metric_series(self) -> dict[str, list[tuple[int, float]]]:
        """Metrics logged with a step (learning curves): key -> [(step, value)]."""
        out: dict[str, list] = {}
        for m in (self.run or {}).get("metrics") or []:
            if m.get("step") is not None and m.get("value") is not None:
                out.setdefault(m["key"], []).append((int(m["step"]), float(m["value"])))
        return out


@dataclass
class ReportData:
    pipeline: str | None
    pipeline_run: int | None
    steps: list[StepData] = field(default_factory=list)
    extra_runs: dict[str, list[dict]] = field(default_factory=dict)   # stage -> runs (sil, ...)
    store_path: str = ""
    run_status: str | None = None       # the pipeline run's status: finished | failed | interrupted | running | killed
    run_error: str | None = None

    def by_stage(self, stage: str) -> list[StepData]:
        return [s for s in self.steps if s.stage == stage]

    def first_ok(self, stage: str) -> StepData | None:
        for s in self.by_stage(stage):
            if s.ok:
                return s
        return None


def _load_step(store, name, stage, status, run_id) -> StepData:
    sd = StepData(name=name, stage=stage, status=status, run_id=run_id)
    if run_id is None:
        return sd
    try:
        sd.run = store.get_run(run_id)
    except PhevcalError:
        return sd
    rp = (sd.run.get("params") or {}).get("result_path")
    if rp and Path(rp).exists() and sd.run.get("status") == "finished":
        try:
            sd.result = json.loads(Path(rp).read_text())
        except (OSError, json.JSONDecodeError):
            sd.result = None
    return sd


def latest_pipeline_run(store, name: str | None = None) -> dict | None:
    """The newest pipeline run (of pipeline ``name``) that recorded its steps -- finished or not."""
    for r in store.list_runs(stage="pipeline", limit=500):
        if name is None or (r.get("params") or {}).get("pipeline") == name:
            if (r.get("params") or {}).get("steps") or r["status"] != "finished":
                return r
    return None


def process_alive(run: dict) -> bool:
    """Whether the process that recorded ``run`` still runs (same host, pid alive)."""
    import os
    import socket
    pid, host = run.get("pid"), run.get("host")
    if not pid or host != socket.gethostname():
        return host != socket.gethostname()        # another machine: cannot tell, assume alive
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _steps_of(store, run: dict) -> dict:
    """The steps of a pipeline run: its recorded ``steps`` (kept up to date while it runs), or, for a
    run that recorded none (killed by an older phevcal), the stage runs that name it."""
    steps = dict((run.get("params") or {}).get("steps") or {})
    if not steps:
        for r in reversed(store.list_runs(limit=5000)):
            p = r.get("params") or {}
            if r["stage"].startswith("pipeline:") and p.get("pipeline_run") == run["id"]:
                steps[p.get("step", r["stage"])] = {"stage": r["stage"].split(":", 1)[1], "status": r["status"],
                                                    "run_id": r["id"]}
    if run["status"] == "running" and not process_alive(run):
        # the pipeline's process is gone without recording its end (SIGKILL, power loss)
        steps = {n: {**s, "status": {"running": "killed", "pending": "not_run"}.get(s.get("status"), s.get("status"))}
                 for n, s in steps.items()}
    for n, s in steps.items():        # a stage run's own record is the truth about it
        if s.get("run_id") and s.get("status") in ("running", "killed"):
            try:
                st = store.get_run(s["run_id"])["status"]
            except PhevcalError:
                continue
            if st != "running":
                s["status"] = st
    return steps


def collect(store, *, pipeline_run: int | None = None, pipeline_name: str | None = None,
            steps: dict | None = None) -> ReportData:
    """Gather a report's data. ``steps`` (name -> {stage, status, run_id}) is given by the runner
    while the pipeline run is still going (the report is its last step)."""
    run_status = run_error = None
    if steps is None:
        if pipeline_run is not None:
            run = store.get_run(pipeline_run)
            if run["stage"] == "pipeline":
                steps = _steps_of(store, run)
                pipeline_name = (run.get("params") or {}).get("pipeline")
            elif run["stage"].startswith("pipeline:"):
                p = run.get("params") or {}
                steps = {p.get("step", run["stage"]): {"stage": run["stage"].split(":", 1)[1],
                                                       "status": run["status"], "run_id": run["id"]}}
                pipeline_name = p.get("pipeline")
            else:
                raise PhevcalError(f"run {pipeline_run} is a '{run['stage']}' run, not a pipeline run",
                                   fix="pass the id of a 'pipeline' run (phevcal runs list), or --pipeline NAME")
        else:
            run = latest_pipeline_run(store, pipeline_name)
            if run is None:
                what = f"of pipeline '{pipeline_name}'" if pipeline_name else ""
                raise PhevcalError(f"no pipeline run {what} in the tracking store".replace("  ", " "),
                                   file=store.path, fix="run 'phevcal demo' or 'phevcal run pipelines/paper.toml' first")
            pipeline_run = run["id"]
            pipeline_name = (run.get("params") or {}).get("pipeline")
            steps = _steps_of(store, run)
        run_status, run_error = run["status"], run.get("error")
        if run_status == "running" and not process_alive(run):
            run_status = "killed"
    data = ReportData(pipeline=pipeline_name, pipeline_run=pipeline_run, store_path=str(store.path),
                      run_status=run_status, run_error=run_error)
    # in pipeline order (the store keeps JSON keys sorted; the runner records each step's position)
    items = sorted(steps.items(), key=lambda kv: (kv[1].get("order") is None, kv[1].get("order") or 0))
    for name, s in items:
        if s.get("stage") == "report":
            continue
        data.steps.append(_load_step(store, name, s.get("stage"), s.get("status"), s.get("run_id")))
    for stage, limit in (("sil", 20), ("train-agent", 200)):
        try:
            data.extra_runs[stage] = [store.get_run(r["id"]) for r in
                                      store.list_runs(stage=stage, status="finished", limit=limit)]
        except PhevcalError:
            data.extra_runs[stage] = []
    return data
