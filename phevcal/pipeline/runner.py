"""The caching pipeline runner.

For each step, in file order:

1. its upstream artifacts come from the steps it ``needs`` (hard) and runs ``after`` (soft);
2. its cache key is ``sha256(stage, params, input hashes, code hash)``; input hashes are the
   content hashes of upstream artifacts (dataset hash, plant manifest hash, ...) and, for ingest,
   of every raw file;
3. a finished run with that key in the tracking store (``Store.find_finished("pipeline:<stage>",
   key)``) whose artifacts still exist means the step is skipped and its outputs reused;
4. otherwise the stage runs; its JSON document is kept as an artifact
   (``$PHEVCAL_HOME/pipeline/results/<key>/result.json``), its outputs, lineage and metrics are
   recorded, and the run is marked finished; a failure marks it failed and stops the pipeline
   (earlier artifacts are untouched: stages never modify their inputs); Ctrl-C or SIGTERM
   (``phevcal.pipeline.signals``) marks the step and the pipeline run interrupted and re-raises.

A whole pipeline invocation is a run of stage ``pipeline`` whose params list every step with
its decision and the run id that holds its outputs. Resuming after an interruption is the same
command again: finished steps are cache hits.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from phevcal.atomic import atomic_dir
from phevcal.errors import NotBuiltError, PhevcalError
from phevcal.hashing import sha256_file, sha256_json
from phevcal.paths import artifacts_root
from phevcal.pipeline.signals import Terminated, describe, received_sigterm
from phevcal.pipeline.spec import PipelineSpec, StepSpec
from phevcal.pipeline.stages import STAGES, Artifact, code_hash

RESULTS_DIR = "pipeline/results"
PIPELINE_STAGE = "pipeline"


def step_stage_name(uses: str) -> str:
    return f"pipeline:{uses}"


@dataclass
class StepPlan:
    name: str
    uses: str
    action: str                 # run | skip | not_available | blocked | excluded
    reason: str
    key: str | None = None
    run_id: int | None = None   # the run holding the outputs (cached or new)
    outputs: dict[str, Artifact] = field(default_factory=dict)
    status: str | None = None   # after execution: finished | cached | failed | interrupted | not_available | blocked | excluded
    error: str | None = None
    seconds: float | None = None
    metrics: dict = field(default_factory=dict)
    # blocked because these upstream steps have no finished run (outside --only): the pipeline is
    # 'blocked'; empty when it is blocked by a stage that is not built (the pipeline is incomplete)
    blocked_by: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"name": self.name, "stage": self.uses, "action": self.action, "reason": self.reason,
                "status": self.status, "run_id": self.run_id, "cache_key": self.key,
                "blocked_by": self.blocked_by,
                "outputs": {k: a.to_dict() for k, a in self.outputs.items()},
                "error": self.error, "seconds": None if self.seconds is None else round(self.seconds, 3),
                "metrics": self.metrics}


def results_dir(key: str) -> Path:
    return artifacts_root() / RESULTS_DIR / key


def _outputs_exist(outputs: dict[str, Artifact]) -> bool:
    return all((not a.path) or Path(a.path).exists() for a in outputs.values())


def _outputs_from_run(run: dict) -> dict[str, Artifact]:
    outs = (run.get("params") or {}).get("outputs") or {}
    return {k: Artifact.from_dict(v) for k, v in outs.items()}


def _diff_reason(prev: dict | None, now: dict) -> str:
    """Why a step must run, compared with the last finished run of the same step."""
    if prev is None:
        return "never run with these inputs"
    pp = prev.get("params") or {}
    reasons = []
    old, new = pp.get("stage_params", {}), now["stage_params"]
    changed = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
    if changed:
        reasons.append("params changed: " + ", ".join(
            f"{k} {json.dumps(old.get(k))} -> {json.dumps(new.get(k))}" for k in changed[:6]))
    oi, ni = pp.get("inputs", {}), now["inputs"]
    ichanged = sorted(k for k in set(oi) | set(ni) if oi.get(k) != ni.get(k))
    if ichanged:
        reasons.append("inputs changed: " + ", ".join(k.replace("file:", "") for k in ichanged[:6])
                       + (" ..." if len(ichanged) > 6 else ""))
    if pp.get("code_hash") != now["code_hash"]:
        reasons.append("stage code changed")
    return "; ".join(reasons) or "previous run's outputs are missing"


def _store_status(status: str) -> str:
    """The tracking store's status of a pipeline run: it knows finished, failed and interrupted; a
    'blocked' run (a selected stage could not run, its error says why) is recorded as failed."""
    return "failed" if status == "blocked" else status


class Runner:
    """Plans and runs one pipeline against one tracking store."""

    def __init__(self, spec: PipelineSpec, store, *, only: list[str] | None = None,
                 force: list[str] | None = None, argv=None, progress=None, executor=None):
        self.spec = spec
        self.store = store
        self.only = set(only or [])
        self.force = set(force or [])
        self.argv = list(argv if argv is not None else sys.argv)
        self.progress = progress
        self.executor = executor
        for n in self.only | self.force:
            spec.step(n)    # raises a clear error for an unknown name
        self._code_hashes: dict[str, str] = {}
        self._plans: dict[str, StepPlan] = {}

    # ------------------------------------------------------------------ hashing
    def _code(self, uses: str) -> str:
        if uses not in self._code_hashes:
            self._code_hashes[uses] = code_hash(STAGES[uses].code) + STAGES[uses].adapter_fingerprint()[:16]
        return self._code_hashes[uses]

    def _upstream(self, step: StepSpec, plans: dict[str, StepPlan]) -> tuple[dict[str, Artifact], list[str]]:
        """Artifacts from needs/after (later ones win) and the hard needs that have none."""
        missing = [dep for dep in step.needs if not plans[dep].outputs]
        # later steps in file order override earlier ones (diagnose's plant over fit-residual's)
        order = {s.name: i for i, s in enumerate(self.spec.steps)}
        ups: dict[str, Artifact] = {}
        for dep in sorted(set(step.after) | set(step.needs), key=order.get):
            for kind, a in plans[dep].outputs.items():
                if kind == "agents" and kind in ups:     # agents of several training steps: all of them
                    prev = ups[kind]
                    ups[kind] = Artifact(kind, ",".join(x for x in (prev.ref, a.ref) if x), "",
                                         sha256_json([prev.sha256, a.sha256]))
                else:
                    ups[kind] = a
        return ups, missing

    def _identity(self, step: StepSpec, ups: dict[str, Artifact]) -> dict:
        stage = STAGES[step.uses]
        inputs = stage.input_hashes(step.params, ups)
        # every output of every step read (two steps may make the same kind, e.g. two feature reports)
        for dep in sorted(set(step.after) | set(step.needs)):
            for kind, a in sorted(self._plans.get(dep, StepPlan(dep, "", "", "")).outputs.items()):
                inputs[f"{dep}.{kind}"] = a.sha256
        return {"stage": step.uses, "stage_params": step.params,
                "inputs": inputs, "code_hash": self._code(step.uses)}

    # ------------------------------------------------------------------ planning
    def _previous(self, step: StepSpec) -> dict | None:
        for r in self.store.list_runs(stage=step_stage_name(step.uses), status="finished", limit=50):
            pp = r.get("params") or {}
            if pp.get("pipeline") == self.spec.name and pp.get("step") == step.name:
                return r
        return None

    def decide(self, step: StepSpec, plans: dict[str, StepPlan], *, executing: bool) -> StepPlan:
        stage = STAGES[step.uses]
        where = f"stage '{step.name}': "
        if self.only and step.name not in self.only:
            # outside --only: reuse what the store has, run nothing
            plan = StepPlan(step.name, step.uses, "excluded", "not selected by --only")
            ups, missing = self._upstream(step, plans)
            if not missing and stage.unavailable() is None:
                try:
                    ident = self._identity(step, ups)
                    key = sha256_json(ident)
                    hit = self.store.find_finished(step_stage_name(step.uses), key)
                    if hit and _outputs_exist(_outputs_from_run(hit)):
                        plan.key, plan.run_id, plan.outputs = key, hit["id"], _outputs_from_run(hit)
                        plan.reason += f" (outputs of run {hit['id']} reused)"
                        return plan
                except PhevcalError:
                    pass
            # not up to date: --only still uses this step's latest finished outputs, and says so
            prev = self._previous(step)
            if prev is not None and _outputs_exist(_outputs_from_run(prev)):
                plan.run_id, plan.outputs = prev["id"], _outputs_from_run(prev)
                plan.key = prev.get("input_hash")
                plan.reason += f" (outputs of run {prev['id']} reused; it is out of date: run without --only to refresh)"
            return plan
        why_not = stage.unavailable()
        if why_not:
            return StepPlan(step.name, step.uses, "not_available", why_not)
        ups, missing = self._upstream(step, plans)
        if missing:
            pending = [m for m in missing if plans[m].action == "run" and not executing]
            if pending:
                if step.uses != "report":           # the params are checked all the same
                    kinds = set(ups) | {k for d in set(step.needs) | set(step.after)
                                        for k in STAGES[self.spec.step(d).uses].produces}
                    stage.check_params(step.params, kinds, where)
                return StepPlan(step.name, step.uses, "run",
                                f"upstream {', '.join(pending)} will run first; its outputs decide")
            roots = []                  # the steps without a finished run this one waits for
            for m in missing:
                up = plans[m]
                for r in ([m] if up.action == "excluded" else up.blocked_by if up.action == "blocked" else []):
                    if r not in roots:
                        roots.append(r)
            if roots:
                ro = ",".join(roots)
                return StepPlan(step.name, step.uses, "blocked",
                                f"cannot run: its upstream stage{'s' if len(roots) > 1 else ''} "
                                f"{', '.join(roots)} {'have' if len(roots) > 1 else 'has'} no finished run, "
                                f"so {'their' if len(roots) > 1 else 'its'} outputs do not exist; "
                                f"run without --only, or run {'them' if len(roots) > 1 else 'it'} first "
                                f"(--only {ro}{',' + step.name if step.name not in roots else ''})",
                                blocked_by=roots)
            return StepPlan(step.name, step.uses, "blocked",
                            f"needs {', '.join(missing)}, which has no outputs "
                            f"({'; '.join(plans[m].action + ': ' + plans[m].reason for m in missing)})")
        if step.uses != "report":
            stage.check_params(step.params, ups.keys(), where)
        ident = self._identity(step, ups)
        key = sha256_json(ident)
        if step.name in self.force:
            return StepPlan(step.name, step.uses, "run", "forced (--force)", key=key)
        hit = self.store.find_finished(step_stage_name(step.uses), key)
        if hit is not None:
            outs = _outputs_from_run(hit)
            if _outputs_exist(outs) and results_dir(key).joinpath("result.json").exists():
                return StepPlan(step.name, step.uses, "skip",
                                f"unchanged: finished run {hit['id']} has the same inputs, params and code",
                                key=key, run_id=hit["id"], outputs=outs)
            return StepPlan(step.name, step.uses, "run",
                            f"finished run {hit['id']} matches but its artifacts are gone", key=key)
        return StepPlan(step.name, step.uses, "run", _diff_reason(self._previous(step), ident), key=key)

    def plan(self) -> list[StepPlan]:
        """What would run and why (nothing is executed)."""
        plans: dict[str, StepPlan] = {}
        self._plans = plans
        for step in self.spec.steps:
            plans[step.name] = self.decide(step, plans, executing=False)
        return list(plans.values())

    # ------------------------------------------------------------------ execution
    def _execute(self, step: StepSpec, plan: StepPlan, ups: dict[str, Artifact], pipeline_run: int, on_start=None):
        stage = STAGES[step.uses]
        ident = self._identity(step, ups)
        params = {"pipeline": self.spec.name, "step": step.name, "pipeline_run": pipeline_run, **ident}
        where = f"stage '{step.name}': "
        argv = stage.argv(step.params, ups, where) if step.uses != "report" else ["report"]
        rid = self.store.start_run(step_stage_name(step.uses), params, argv, input_hash=plan.key)
        plan.run_id = rid
        if on_start is not None:
            on_start()
        for a in ups.values():
            self.store.add_lineage(rid, artifact_sha256=a.sha256, path=a.path or None, kind=a.kind)
        t0 = time.monotonic()
        try:
            if step.uses == "report":
                out = self._run_report(step, pipeline_run)
            else:
                out = self._run_stage(step, ups, rid, where)
            rdir = results_dir(plan.key)
            if rdir.exists():                      # a previous (forced / artifact-less) run's record
                import shutil
                shutil.rmtree(rdir)
            with atomic_dir(rdir) as tmp:
                (tmp / "result.json").write_text(json.dumps(out.result, indent=1, sort_keys=True, default=str))
            res_path = rdir / "result.json"
            self.store.log_artifact(rid, "stage-result", res_path, sha256_file(res_path))
            for a in out.outputs.values():
                # one row per directory: an agents output stands for several (its ref lists them)
                for path in a.paths():
                    self.store.log_artifact(rid, a.kind, path, a.sha256 if a.path else None)
            for sha, path, kind in getattr(out, "lineage", []):
                self.store.add_lineage(rid, artifact_sha256=sha, path=path, kind=kind)
            if out.metrics:
                self.store.log_metrics(rid, out.metrics)
            self.store.log_params(rid, {"outputs": {k: a.to_dict() for k, a in out.outputs.items()},
                                        "result_path": str(res_path)})
            self.store.finish_run(rid, "finished")
            plan.outputs, plan.metrics, plan.status = out.outputs, out.metrics, "finished"
        except NotBuiltError as e:
            self.store.finish_run(rid, "failed", error=str(e))
            plan.status, plan.action, plan.error = "not_available", "not_available", str(e)
        except PhevcalError as e:
            if received_sigterm():
                self._interrupted(rid, plan, "SIGTERM")
                raise Terminated() from e
            self.store.finish_run(rid, "failed", error=str(e)[:2000])
            plan.status, plan.error = "failed", str(e)
        except KeyboardInterrupt as e:
            self._interrupted(rid, plan, describe(e))
            raise
        except Exception as e:  # noqa: BLE001 -- SIGTERM to the process group: the pool's workers died first
            if received_sigterm():
                self._interrupted(rid, plan, "SIGTERM")
                raise Terminated() from e
            self._failed(rid, plan, e)
        finally:
            plan.seconds = time.monotonic() - t0

    def _interrupted(self, rid, plan, why):
        self.store.finish_run(rid, "interrupted", error=f"interrupted ({why})")
        plan.status, plan.error = "interrupted", f"interrupted ({why})"

    def _failed(self, rid, plan, e):
        import traceback
        tb = traceback.format_exc(limit=6)
        self.store.finish_run(rid, "failed", error=f"{type(e).__name__}: {e}\n{tb}"[:4000])
        plan.status, plan.error = "failed", f"{type(e).__name__}: {e}"

    def _run_stage(self, step: StepSpec, ups: dict[str, Artifact], rid: int, where: str):
        """Run the stage in the driver, or fan it out over its items on the executor."""
        from phevcal.pipeline.executors import SerialExecutor
        from phevcal.pipeline.stages import fan_out_items, merge_fan_out, run_stage_task
        stage = STAGES[step.uses]
        items = fan_out_items(step.params)
        if not items:
            return stage.run(step.params, ups, where)
        base = {k: v for k, v in step.params.items() if k != "fan_out"}
        payloads = [{"uses": step.uses, "params": {**base, **it}, "where": where, "stage": stage,
                     "upstream": {k: a.to_dict() for k, a in ups.items()}} for it in items]
        ex = self.executor or SerialExecutor()
        if self.progress:
            self.progress(-1, len(items), step.name, f"fanning out {len(items)} tasks on {ex.describe()}")
        def tick(done, total):
            if self.progress:
                self.progress(-1, total, step.name, f"{done}/{total} tasks done")
        task_results = ex.map(run_stage_task, payloads, progress=tick)
        for it, t in zip(items, task_results):       # the driver records what the workers measured
            label = ",".join(f"{k}={v}" for k, v in it.items())
            for stage_name, key, value, stp in t["recorded_metrics"]:
                self.store.log_metric(rid, f"{key}[{label}]", value, step=stp)
        out = merge_fan_out(items, task_results)
        out.result["executor"] = ex.describe()
        return out

    def _run_report(self, step: StepSpec, pipeline_run: int):
        from phevcal.pipeline.stages import StageOutput
        from phevcal.report.build import build_report
        out_dir = step.params.get("out") or str(artifacts_root() / "reports" / self.spec.name)
        steps = {n: {"stage": p.uses, "status": p.status or ("cached" if p.action == "skip" else p.action),
                     "run_id": p.run_id} for n, p in self._plans.items() if n != step.name}
        info = build_report(self.store, pipeline_run=pipeline_run, out_dir=out_dir, steps=steps,
                            title=step.params.get("title"), pipeline_name=self.spec.name)
        art = Artifact("report", info["html"], info["html"], sha256_file(info["html"]))
        return StageOutput(outputs={"report": art}, result=info,
                           metrics={"report_sections_filled": float(info["sections_filled"])})

    def run(self) -> dict:
        """Run the pipeline; returns the summary (also recorded as the pipeline run's params)."""
        spec_params = {"pipeline": self.spec.name, "path": str(self.spec.path),
                       "only": sorted(self.only), "force": sorted(self.force)}
        self.mark_killed_runs()
        prid = self.store.start_run(PIPELINE_STAGE, spec_params, self.argv)
        plans: dict[str, StepPlan] = {}
        self._plans = plans
        status = "finished"
        error = None
        t0 = time.monotonic()
        try:
            for i, step in enumerate(self.spec.steps):
                if self.progress:
                    self.progress(i, len(self.spec.steps), step.name, "planning")
                try:
                    plan = self.decide(step, plans, executing=True)
                except PhevcalError as e:
                    plan = StepPlan(step.name, step.uses, "run", "", status="failed", error=str(e))
                    plans[step.name] = plan
                    status, error = "failed", f"stage '{step.name}': {e}"
                    break
                plans[step.name] = plan
                if plan.action == "run":
                    if self.progress:
                        self.progress(i, len(self.spec.steps), step.name, f"running ({plan.reason})")
                    ups, _ = self._upstream(step, plans)
                    plan.status = "running"
                    self._execute(step, plan, ups, prid, on_start=lambda: self._checkpoint(prid, plans))
                    if plan.status == "failed":
                        status, error = "failed", f"stage '{step.name}' failed: {plan.error}"
                        break
                    if plan.status == "not_available":
                        plan.reason = plan.error or plan.reason
                else:
                    plan.status = {"skip": "cached"}.get(plan.action, plan.action)
                self._checkpoint(prid, plans)
            # steps never reached after a failure
            for step in self.spec.steps:
                if step.name not in plans:
                    plans[step.name] = StepPlan(step.name, step.uses, "not_reached",
                                                "not reached: an earlier stage failed", status="not_reached")
            blocked = [p for p in plans.values() if p.status == "blocked" and p.blocked_by]
            if status == "finished" and blocked:
                # a selected stage could not run at all: not 'finished', and not 'nothing to do'
                status = "blocked"
                error = "; ".join(f"stage '{p.name}' {p.reason}" for p in blocked)
        except KeyboardInterrupt as e:
            status, error = "interrupted", f"interrupted ({describe(e)})"
            for step in self.spec.steps:
                plans.setdefault(step.name, StepPlan(step.name, step.uses, "not_reached",
                                                     "not reached: interrupted", status="not_reached"))
            self._record_pipeline(prid, plans, status, error, time.monotonic() - t0)
            raise
        summary = self._record_pipeline(prid, plans, status, error, time.monotonic() - t0)
        return summary

    def mark_killed_runs(self) -> list[int]:
        """Pipeline and stage runs still marked ``running`` whose process on this machine is gone (killed
        with SIGKILL, power loss): mark them interrupted, so the store says what happened."""
        from phevcal.report.data import process_alive
        out = []
        for r in self.store.list_runs(status="running", limit=1000):
            if (r["stage"] == PIPELINE_STAGE or r["stage"].startswith("pipeline:")) and not process_alive(r):
                self.store.finish_run(r["id"], "interrupted",
                                      error=f"killed: process {r.get('pid')} ended without recording the end of "
                                            "this run (found by the next pipeline run)")
                out.append(r["id"])
        return out

    def _checkpoint(self, prid, plans) -> None:
        """Record the steps as they stand (decided, running, done; the rest 'pending') in the pipeline
        run, so that a run killed without a chance to clean up (SIGKILL, power loss) still tells the
        report what finished."""
        steps = {}
        for i, st in enumerate(self.spec.steps):
            p = plans.get(st.name)
            steps[st.name] = ({"stage": st.uses, "status": "pending", "run_id": None, "reason": "not reached yet",
                               "error": None, "order": i} if p is None else
                              {"stage": p.uses, "status": p.status or "pending", "run_id": p.run_id,
                               "reason": p.reason, "error": p.error, "order": i})
        self.store.log_params(prid, {"steps": steps})

    def _record_pipeline(self, prid, plans, status, error, seconds) -> dict:
        steps = [p.to_dict() for p in plans.values()]
        ran = [p.name for p in plans.values() if p.status == "finished"]
        missing = [p.name for p in plans.values() if p.status == "not_available"
                   or (p.status == "blocked" and not p.blocked_by)]
        summary = {"pipeline": self.spec.name, "path": str(self.spec.path), "run_id": prid,
                   "status": status, "error": error, "steps": steps, "ran": ran,
                   "cached": [p.name for p in plans.values() if p.status == "cached"],
                   "blocked": [p.name for p in plans.values() if p.status == "blocked" and p.blocked_by],
                   "not_available": missing, "complete": status == "finished" and not missing,
                   "nothing_to_do": status == "finished" and not ran, "seconds": round(seconds, 3)}
        try:
            order = {st.name: i for i, st in enumerate(self.spec.steps)}
            self.store.log_params(prid, {"steps": {p.name: {"stage": p.uses, "status": p.status,
                                                              "run_id": p.run_id, "reason": p.reason,
                                                              "error": p.error, "order": order.get(p.name)}
                                                   for p in plans.values()},
                                         "complete": summary["complete"]})
            self.store.finish_run(prid, _store_status(status), error=error)
        except KeyboardInterrupt:           # a second Ctrl-C while recording: finish anyway
            self.store.finish_run(prid, _store_status(status), error=error)
            raise
        return summary
