"""The stages a pipeline can use, and how the runner calls each one.

A stage here is an *adapter* around a room's stage: it knows

- which CLI command (``phevcal <command>``) implements it and which parameters that command takes
  (introspected from the typer app, so the pipeline file is checked against the real options);
- which upstream artifacts it reads (``consumes``: dataset, features, plant, agents) and which
  option names carry them;
- how to find the artifacts it wrote in its ``--json`` document (``produces``);
- which source packages make up its code (their hash is part of the cache key).

The stage is called in-process through the typer app (``app(argv, standalone_mode=False)`` with
stdout captured as its JSON document; stderr — progress bars — passes through). This is the
documented interface of every room (each issue specifies its command's flags and ``--json``
output), so the runner works with whatever a room has landed, and a stage whose command is still
the ``not built`` stub is reported as *not available*, never run or faked.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from phevcal.errors import NotBuiltError, PhevcalError
from phevcal.hashing import sha256_bytes, sha256_file, sha256_json


@dataclass(frozen=True)
class Artifact:
    """An artifact passed between stages: its kind, a reference a command accepts, its hash."""

    kind: str            # dataset | features | plant | agents | evaluation | report
    ref: str             # what the next command gets (NAME@VERSION or a path)
    path: str            # where it lives on disk ('' when it is only the JSON result)
    sha256: str

    def to_dict(self) -> dict:
        return {"kind": self.kind, "ref": self.ref, "path": self.path, "sha256": self.sha256}

    @classmethod
    def from_dict(cls, d: dict) -> "Artifact":
        return cls(kind=d["kind"], ref=d["ref"], path=d.get("path", ""), sha256=d["sha256"])

    def paths(self) -> list[str]:
        """The directories (or files) this artifact stands for. One ``path`` when it has one; else
        every comma-separated piece of ``ref`` that is a path or a NAME@VERSION of its kind (the
        agents of a train-agent step, the outputs of a fan-out step, the agents of several steps
        an evaluate step reads). Pieces that resolve to nothing are left out."""
        if self.path:
            return [self.path]
        from phevcal import refs
        kinds = REF_KINDS.get(self.kind)
        out = []
        for piece in (x.strip() for x in (self.ref or "").split(",")):
            if not piece:
                continue
            if ("/" in piece or "\\" in piece) and Path(piece).exists():
                out.append(piece)
            elif kinds is not None:
                with contextlib.suppress(PhevcalError):
                    out.append(str(refs.resolve(kinds, piece)))
        return out


# artifact kind -> the refs kind its NAME@VERSION resolves under (phevcal.refs)
REF_KINDS = {"dataset": "datasets", "plant": "plants", "agents": "agents", "agent": "agents"}


@dataclass
class StageOutput:
    outputs: dict[str, Artifact]
    result: dict                       # the stage's --json document
    metrics: dict[str, float] = field(default_factory=dict)
    lineage: list = field(default_factory=list)     # extra inputs read: (sha256, path, kind)


# ---------------------------------------------------------------------------------- code hash
def code_hash(packages: tuple[str, ...]) -> str:
    """Hash of the source files (``*.py``, ``*.toml``, ``*.csv``, ``*.json``) of these packages.

    ``packages`` are paths relative to the phevcal package (``"ingest"``, ``"cli/ingest_cmd.py"``).
    """
    root = Path(__file__).resolve().parent.parent
    parts = []
    for pkg in packages:
        p = root / pkg
        files = [p] if p.is_file() else sorted(
            x for x in p.rglob("*") if x.is_file() and x.suffix in (".py", ".toml", ".csv", ".json", ".m")
            and "__pycache__" not in x.parts) if p.exists() else []
        for f in files:
            parts.append((str(f.relative_to(root)), sha256_file(f)))
    return sha256_json(parts)


# ---------------------------------------------------------------------------------- the CLI
def _cli_command(name: str):
    """The click command object of ``phevcal <name>``."""
    import typer.main

    from phevcal.cli.main import app
    grp = typer.main.get_command(app)
    cmd = grp.commands.get(name) if hasattr(grp, "commands") else None
    if cmd is None:
        raise PhevcalError(f"phevcal has no command '{name}'", fix="update phevcal")
    return cmd


def command_available(name: str) -> str | None:
    """None if ``phevcal <name>`` is built, else the reason it is not."""
    from phevcal.cli.main import COMMANDS
    mod = dict((n, m) for n, m in COMMANDS).get(name)
    if mod is None:
        return f"'phevcal {name}' does not exist"
    m = importlib.import_module(f"phevcal.cli.{mod}")
    doc = (getattr(m, "command", None).__doc__ or "")
    if "[not built yet]" in doc:
        return f"'phevcal {name}' is not built yet"
    return None


def command_options(name: str) -> dict:
    """{param_name: click.Parameter} of ``phevcal <name>``."""
    out = {}
    for p in _cli_command(name).params:
        if p.name in ("ctx", "help", "as_json", "db"):
            continue
        out[p.name] = p
        for o in getattr(p, "opts", []):             # --rate-hz is also accepted as rate_hz
            if o.startswith("--"):
                out.setdefault(o[2:].replace("-", "_"), p)
    return out


def build_argv(command: str, params: dict, where: str = "") -> list[str]:
    """Turn pipeline params into the command's argv, checking each against the real options."""
    import click

    opts = command_options(command)
    argv: list[str] = []
    positional: list[str] = []
    for key, val in params.items():
        p = opts.get(key)
        if p is None:
            known = ", ".join(sorted(opts))
            raise PhevcalError(f"{where}parameter '{key}' is not an option of 'phevcal {command}'",
                               channel=key, fix=f"use one of: {known}")
        if isinstance(p, click.Argument):
            vals = val if isinstance(val, (list, tuple)) else [val]
            positional.extend(str(v) for v in vals)
            continue
        flag = max(p.opts, key=len)
        if getattr(p, "is_flag", False):
            if val:
                argv.append(flag)
            elif p.secondary_opts:
                argv.append(max(p.secondary_opts, key=len))
            continue
        if val is None:
            continue
        if isinstance(val, (list, tuple)):
            if p.multiple:
                for v in val:
                    argv += [flag, str(v)]
            else:
                argv += [flag, ",".join(str(v) for v in val)]
        else:
            argv += [flag, str(val)]
    return positional + argv


def invoke_cli(argv: list[str]) -> dict:
    """Run ``phevcal <argv> --json`` in-process; return its JSON document or raise PhevcalError."""
    import click
    import typer.main

    from phevcal.cli.main import app
    cmd = typer.main.get_command(app)
    out = io.StringIO()
    err = io.StringIO()

    class _Tee(io.TextIOBase):          # stderr: shown live and kept for the error message
        def write(self, s):
            err.write(s)
            try:
                return _real_err.write(s)
            except Exception:  # noqa: BLE001
                return len(s)

        def flush(self):
            with contextlib.suppress(Exception):
                _real_err.flush()

    import sys
    _real_err = sys.stderr
    code = 0
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(_Tee()):
            rv = cmd.main(args=list(argv) + ["--json"], prog_name="phevcal", standalone_mode=False)
        if isinstance(rv, int):
            code = rv
    except click.exceptions.Exit as e:
        code = e.exit_code
    except click.UsageError as e:
        raise PhevcalError(f"'phevcal {' '.join(argv)}': {e.format_message()}",
                           fix="check the stage's params in the pipeline file") from None
    except click.Abort:                 # click turns Ctrl-C / SIGTERM (phevcal.pipeline.signals) into Abort
        from phevcal.pipeline.signals import Terminated, received_sigterm
        raise (Terminated() if received_sigterm() else KeyboardInterrupt()) from None
    if code:
        msg = [ln for ln in err.getvalue().strip().splitlines() if ln.strip()]
        last = msg[-1] if msg else f"exit code {code}"
        if code == NotBuiltError.exit_code:
            raise NotBuiltError(last.removeprefix("error: "))
        raise PhevcalError(f"'phevcal {argv[0]}' failed (exit {code}): {last.removeprefix('error: ')}")
    text = out.getvalue().strip()
    try:
        return json.loads(text) if text else {}
    except json.JSONDecodeError:
        # a command may print log lines before its document: take the last JSON object
        start = text.rfind("\n{")
        try:
            return json.loads(text[start + 1:] if start >= 0 else text)
        except json.JSONDecodeError:
            raise PhevcalError(f"'phevcal {argv[0]} --json' did not print a JSON document",
                               fix="report this to the stage's owner") from None


# ---------------------------------------------------------------------------------- helpers
def _ref_from(result: dict, kind: str) -> tuple[str, str] | None:
    """Find ``(name, version)`` of a written artifact of ``kind`` ('plant', 'dataset', ...)."""
    cands = [result.get(kind), result.get(f"{kind}_written"), result.get(f"new_{kind}")]
    for c in cands:
        if isinstance(c, dict) and c.get("name") and c.get("version") is not None:
            return str(c["name"]), str(c["version"])
        if isinstance(c, str) and c:
            name, _, ver = c.partition("@")
            if ver:
                return name, ver
    if kind == "dataset" and result.get("name") and result.get("version") is not None:
        return str(result["name"]), str(result["version"])
    return None


def _version_str(v: str) -> str:
    return v if str(v).startswith("v") else f"v{v}"


def _artifact_for(kind: str, result: dict, refs_kind: str) -> Artifact | None:
    from phevcal import refs
    nv = _ref_from(result, kind)
    if nv is None:
        return None
    name, ver = nv
    ref = f"{name}@{_version_str(ver)}"
    try:
        path = refs.resolve(refs_kind, ref)
    except PhevcalError:
        return None
    sha = None
    man = path / "manifest.json"
    if man.exists():
        with contextlib.suppress(Exception):
            m = json.loads(man.read_text())
            sha = m.get("hash") or m.get("content_hash") or m.get("sha256")
    if kind == "dataset" and result.get("hash"):
        sha = result["hash"]
    if not sha:
        from phevcal.hashing import sha256_tree
        sha = sha256_tree(path)
    return Artifact(kind=kind, ref=ref, path=str(path), sha256=str(sha))


def _result_artifact(kind: str, result: dict) -> Artifact:
    """An output that is only the stage's JSON document (e.g. a feature report, an evaluation)."""
    return Artifact(kind=kind, ref="", path="", sha256=sha256_json(result))


def _numeric_metrics(prefix: str, d: dict) -> dict[str, float]:
    out = {}
    for k, v in d.items():
        if isinstance(v, bool):
            continue
        if isinstance(v, (int, float)):
            out[f"{prefix}{k}"] = float(v)
    return out


# ---------------------------------------------------------------------------------- stages
@dataclass
class Stage:
    """One stage the runner knows; see the module docstring."""

    uses: str
    command: str
    consumes: dict[str, str]           # upstream artifact kind -> option name it is passed as
    produces: tuple[str, ...]
    code: tuple[str, ...]
    optional_consumes: tuple[str, ...] = ()
    description: str = ""

    # -- availability ---------------------------------------------------------------------
    def unavailable(self) -> str | None:
        return command_available(self.command)

    def adapter_fingerprint(self) -> str:
        """Hash of this adapter's own code where it shapes the outputs (part of the cache key)."""
        return ""

    # -- inputs ---------------------------------------------------------------------------
    def file_inputs(self, params: dict) -> list[Path]:
        """Files named by params (hashed into the cache key); only ingest reads raw files."""
        return []

    def input_hashes(self, params: dict, upstream: dict[str, Artifact]) -> dict:
        h = {k: a.sha256 for k, a in sorted(upstream.items())}
        for f in self.file_inputs(params):
            h[f"file:{f}"] = sha256_file(f)
        return h

    def argv(self, params: dict, upstream: dict[str, Artifact], where: str = "") -> list[str]:
        p = {k: v for k, v in params.items() if k != "fan_out"}
        opts = command_options(self.command)
        for kind, opt in self.consumes.items():
            if kind in upstream and opt not in p and (kind not in self.optional_consumes or opt in opts):
                ref = upstream[kind].ref
                if not ref:
                    continue
                p[opt] = ref.split(",") if (opt in opts and getattr(opts[opt], "multiple", False)) else ref
        return [self.command] + build_argv(self.command, p, where)

    def check_params(self, params: dict, upstream_kinds, where: str = "") -> None:
        fake = {k: Artifact(k, "x", "", "0") for k in upstream_kinds}
        items = fan_out_items(params)
        self.argv({**params, **items[0]} if items else params, fake, where)

    # -- run ------------------------------------------------------------------------------
    def run(self, params: dict, upstream: dict[str, Artifact], where: str = "") -> StageOutput:
        missing = [k for k in self.consumes if k not in upstream and k not in self.optional_consumes
                   and self.consumes[k] not in params]
        if missing:
            raise PhevcalError(f"{where}needs {', '.join(missing)} from an earlier stage",
                               fix="add the stage that makes it to 'needs'")
        result = invoke_cli(self.argv(params, upstream, where))
        return StageOutput(outputs=self.outputs(result, params, upstream), result=result,
                           metrics=self.metrics(result))

    def outputs(self, result: dict, params: dict, upstream=None) -> dict[str, Artifact]:
        return {k: _result_artifact(k, result) for k in self.produces}

    def metrics(self, result: dict) -> dict[str, float]:
        return {}


class IngestStage(Stage):
    def file_inputs(self, params):
        import glob
        pats = params.get("inputs", [])
        pats = [pats] if isinstance(pats, str) else pats
        files: list[Path] = []
        for pat in pats:
            hits = sorted(glob.glob(str(pat)))
            if not hits:
                raise PhevcalError(f"no files match '{pat}'", file=pat, channel="inputs",
                                   fix="check the ingest stage's inputs in the pipeline file "
                                       "(paths are relative to the current directory)")
            files += [Path(h) for h in hits if Path(h).is_file() and not h.endswith((".md", ".py"))]
        return files

    def argv(self, params, upstream, where=""):
        """The equivalent command line (recorded with the run)."""
        out = [self.command] + [str(f) for f in self.file_inputs(params)]
        for k, v in params.items():
            if k != "inputs":
                out += [f"--{k.replace('_', '-')}", ",".join(map(str, v)) if isinstance(v, list) else str(v)]
        return out

    # params of the ingest stage -> keyword of phevcal.ingest.ingest (the stage function)
    FUNC_PARAMS = {"name": "name", "format": "fmt", "mapping": "mapping", "rate_hz": "rate_hz",
                   "for": "for_stages", "skip_bad": "skip_bad", "max_gap_s": "max_gap_s",
                   "fuel_density_gpl": "fuel_density_gpl"}

    def unavailable(self):
        try:
            from phevcal.ingest import ingest  # noqa: F401
        except ImportError as e:
            return f"phevcal.ingest is not built yet ({e})"
        return None

    def check_params(self, params, upstream_kinds, where=""):
        bad = set(params) - set(self.FUNC_PARAMS) - {"inputs"}
        if bad:
            raise PhevcalError(f"{where}unknown ingest parameters {sorted(bad)}", channel=sorted(bad)[0],
                               fix=f"use: inputs, {', '.join(self.FUNC_PARAMS)}")
        if "name" not in params:
            raise PhevcalError(f"{where}the ingest stage needs params.name (the dataset name)",
                               channel="name", fix='add name = "sample"')
        self.file_inputs(params)

    def run(self, params, upstream, where=""):
        """Calls the stage function phevcal.ingest.ingest (not the CLI): the runner records it."""
        from phevcal.cli.common import log
        from phevcal.ingest import ingest
        self.check_params(params, (), where)
        kw = {self.FUNC_PARAMS[k]: v for k, v in params.items() if k in self.FUNC_PARAMS and k != "name"}
        if "for_stages" in kw and isinstance(kw["for_stages"], str):
            kw["for_stages"] = [kw["for_stages"]]
        res = ingest(self.file_inputs(params), params["name"], progress=log, **kw)
        result = dict(res.manifest)
        result.update(path=str(res.path), reused=res.reused, rejected=res.rejected)
        out = StageOutput(outputs={"dataset": Artifact("dataset", f"{res.manifest['name']}@v{res.manifest['version']}",
                                                        str(res.path), res.manifest["hash"])},
                          result=result, metrics={k: float(v) for k, v in res.metrics.items()
                                                  if isinstance(v, (int, float)) and not isinstance(v, bool)})
        out.lineage = [(s["sha256"], s["path"], "source") for s in res.sources]
        return out

    def outputs(self, result, params, upstream=None):
        a = _artifact_for("dataset", result, "datasets")
        if a is None:
            raise PhevcalError("ingest did not report the dataset it wrote (name/version)",
                               fix="check 'phevcal ingest --json'")
        return {"dataset": a}

    def metrics(self, result):
        tests = result.get("tests") or []
        return {"tests": float(len(tests))}


class PlantStage(Stage):
    """fit-residual and diagnose: they write a plant version."""

    def outputs(self, result, params, upstream=None):
        out = {k: _result_artifact(k, result) for k in self.produces if k != "plant"}
        a = _artifact_for("plant", result, "plants")
        if a is None and "plant" in (upstream or {}) and "plant" in result and result["plant"] is None:
            a = upstream["plant"]           # nothing new (e.g. diagnose traced no effect): the same plant
        if a is None:
            raise PhevcalError(f"'phevcal {self.command}' did not report the plant version it wrote",
                               fix="its --json must carry plant: {name, version}")
        out["plant"] = a
        return out


class AgentsStage(Stage):
    """train-agent: its --json lists the agents written (``agents: [{name, path, config, curve}]``)."""

    def outputs(self, result, params, upstream=None):
        agents = [a for a in (result.get("agents") or []) if isinstance(a, dict)]
        refs_, shas = [], []
        for ag in agents:
            p = ag.get("path")
            if p:
                refs_.append(str(p))
                man = Path(p) / "manifest.json"
                shas.append(sha256_file(man) if man.exists() else sha256_json(ag.get("config")))
        if not refs_:
            raise PhevcalError("'phevcal train-agent' reported no agent it wrote",
                               fix="its --json must carry agents: [{name, path, ...}]")
        # one artifact for all the agents of the step; 'path' empty as they are several directories
        return {"agents": Artifact("agents", ",".join(refs_), "", sha256_json(shas))}

    def metrics(self, result):
        out = {}
        for ag in result.get("agents") or []:
            if isinstance(ag, dict) and ag.get("curve"):
                out[f"final_return[{ag.get('name')}]"] = float(ag["curve"][-1].get("return", float("nan")))
                out[f"train_wall_s[{ag.get('name')}]"] = float(ag.get("train_wall_s") or 0.0)
        return out


class EvaluateStage(Stage):
    """evaluate, with its per-step trajectories (``--traces``) for the report's Fig. 18 and Fig. 20.

    ``phevcal evaluate --traces --json`` returns, beside the scores, the trajectory of every run they
    were computed from (``trajectories``: strategy, seed, cycle, channels per plant step); the runner
    asks for them unless the pipeline file sets ``traces = false``.
    """

    def argv(self, params, upstream, where=""):
        return super().argv({"traces": True, **params}, upstream, where)


class ReportStage(Stage):
    """The report: built by phevcal.report from the tracking store (my own room)."""

    def unavailable(self):
        return None

    def check_params(self, params, upstream_kinds, where=""):
        allowed = {"out", "title"}
        bad = set(params) - allowed
        if bad:
            raise PhevcalError(f"{where}unknown report parameters {sorted(bad)}",
                               fix=f"allowed: {sorted(allowed)}")

    def run(self, params, upstream, where=""):
        raise AssertionError("the runner builds the report itself")  # pragma: no cover


class PythonStage(Stage):
    """A step that calls a Python function: ``params.function = "package.module:name"``.

    The function gets ``(params, inputs)`` (params without ``function``; inputs: kind -> Artifact)
    and returns a dict with ``result`` (JSON-able), optional ``outputs`` ({kind: {ref, path, sha256}})
    and ``metrics`` ({key: number}). Its module's source is part of the cache key. It lets a team add
    a step of its own (and the tests drive the runner with small functions).
    """

    def _fn(self, params):
        spec = params.get("function")
        if not spec or ":" not in str(spec):
            raise PhevcalError("a python stage needs params.function = \"package.module:function\"",
                               channel="function", fix="name the function to call")
        mod, _, name = str(spec).partition(":")
        try:
            m = importlib.import_module(mod)
            return m, getattr(m, name)
        except (ImportError, AttributeError) as e:
            raise PhevcalError(f"cannot import '{spec}': {e}", channel="function",
                               fix="check the module path and function name") from None

    def unavailable(self):
        return None

    def check_params(self, params, upstream_kinds, where=""):
        self._fn(params)

    def input_hashes(self, params, upstream):
        h = super().input_hashes(params, upstream)
        m, _ = self._fn(params)
        if getattr(m, "__file__", None):
            h["function_source"] = sha256_file(m.__file__)
        return h

    def argv(self, params, upstream, where=""):
        return ["python", str(params.get("function"))]

    def run(self, params, upstream, where=""):
        _, fn = self._fn(params)
        r = fn({k: v for k, v in params.items() if k not in ("function", "fan_out")}, dict(upstream))
        outs = {k: (v if isinstance(v, Artifact) else Artifact(kind=k, ref=v.get("ref", ""),
                                                               path=v.get("path", ""), sha256=v["sha256"]))
                for k, v in (r.get("outputs") or {}).items()}
        result = r.get("result", {})
        for k in self.produces:
            outs.setdefault(k, _result_artifact(k, result))
        return StageOutput(outputs=outs, result=result, metrics=dict(r.get("metrics") or {}))


STAGES: dict[str, Stage] = {s.uses: s for s in [
    PythonStage("python", "python", consumes={}, produces=(), code=(),
                description="call a Python function (params.function = 'module:function')"),
    IngestStage("ingest", "ingest", consumes={}, produces=("dataset",),
                code=("ingest", "schema.py", "units.py", "cli/ingest_cmd.py"),
                description="raw logs -> validated, versioned dataset"),
    PlantStage("calibrate", "calibrate", consumes={"dataset": "dataset"}, produces=("plant",),
          code=("physics", "vehicles", "plant", "cli/calibrate_cmd.py"),
          description="fit the physical parameters to the logs"),
    Stage("select-features", "select-features", consumes={"dataset": "dataset", "plant": "base_plant"},
          optional_consumes=("plant",), produces=("features",),
          code=("features", "physics", "vehicles", "cli/features_cmd.py"),
          description="XGBoost importance + Pearson pruning (Fig. 8)"),
    PlantStage("fit-residual", "fit-residual", consumes={"dataset": "dataset", "plant": "base_plant"},
               optional_consumes=("plant",), produces=("plant", "residual"),
               code=("residual", "plant", "physics", "vehicles", "features", "cli/residual_cmd.py"),
               description="residual model zoo -> hybrid plant (Table 2)"),
    PlantStage("diagnose", "diagnose", consumes={"plant": "plant", "dataset": "dataset"},
               produces=("plant", "diagnosis"),
               code=("diagnose", "plant", "physics", "residual", "cli/diagnose_cmd.py"),
               description="trace residuals to effects -> new plant version"),
    AgentsStage("train-agent", "train-agent", consumes={"plant": "plant"}, produces=("agents",),
                code=("control", "env", "plant", "physics", "cli/train_cmd.py"),
                description="TD3 agents (RL-ECMS, conventional RL)"),
    EvaluateStage("evaluate", "evaluate", consumes={"plant": "plant", "agents": "agent"},  # code: + its adapter
          optional_consumes=("agents",), produces=("evaluation",),
          code=("evaluate", "control", "env", "plant", "physics", "cli/evaluate_cmd.py"),
          description="strategy comparison (Tables 4-6)"),
    ReportStage("report", "report", consumes={}, produces=("report",), code=("report",),
                description="HTML report from the tracking store"),
]}


def env_flag(name: str) -> bool:
    return os.environ.get(name, "") not in ("", "0", "false", "no")


__all__ = ["STAGES", "Stage", "Artifact", "StageOutput", "code_hash", "invoke_cli", "build_argv",
           "command_available", "sha256_bytes"]


# ---------------------------------------------------------------------------------- fan-out tasks
def fan_out_items(params: dict) -> list[dict]:
    """The items of a step's ``fan_out`` table: the cartesian product of its lists, in order."""
    import itertools
    fo = params.get("fan_out")
    if not fo:
        return []
    if not isinstance(fo, dict) or not all(isinstance(v, list) and v for v in fo.values()):
        raise PhevcalError("fan_out must be a table of non-empty lists, e.g. fan_out = { seed = [0, 1, 2] }",
                           channel="fan_out", fix="fix the stage's params in the pipeline file")
    keys = list(fo)
    return [dict(zip(keys, combo)) for combo in itertools.product(*(fo[k] for k in keys))]


def run_stage_task(payload: dict) -> dict:
    """One fan-out item, run where the executor puts it (a pool process, a Ray worker).

    The stage's command gets a scratch tracking store, thrown away afterwards: only the driver
    writes the real one. What the command recorded there (metrics such as learning curves) is
    returned so that the driver can record it.
    """
    import sqlite3
    import tempfile

    from phevcal.pipeline.executors import task_info
    uses, params, where = payload["uses"], payload["params"], payload.get("where", "")
    ups = {k: Artifact.from_dict(v) for k, v in payload["upstream"].items()}
    stage = payload.get("stage") or STAGES[uses]
    old = os.environ.get("PHEVCAL_DB")
    with tempfile.TemporaryDirectory(prefix="phevcal-task-") as d:
        scratch = Path(d) / "scratch.db"
        os.environ["PHEVCAL_DB"] = str(scratch)
        try:
            out = stage.run(params, ups, where)
        finally:
            if old is None:
                os.environ.pop("PHEVCAL_DB", None)
            else:
                os.environ["PHEVCAL_DB"] = old
        recorded = []
        if scratch.exists():
            con = sqlite3.connect(str(scratch))
            try:
                recorded = [list(r) for r in con.execute(
                    "SELECT r.stage, m.key, m.value, m.step FROM metrics m JOIN runs r ON r.id = m.run_id "
                    "ORDER BY m.rowid")]
            except sqlite3.Error:
                recorded = []
            finally:
                con.close()
    return {"outputs": {k: a.to_dict() for k, a in out.outputs.items()}, "result": out.result,
            "metrics": out.metrics, "recorded_metrics": recorded, "where": task_info()}


def merge_fan_out(items: list[dict], task_results: list[dict]) -> StageOutput:
    """One StageOutput from the items' results (lists with the same key are concatenated)."""
    results = [t["result"] for t in task_results]
    merged: dict = {"fan_out": [{"item": it, "result": r, "where": t["where"]}
                                for it, r, t in zip(items, results, task_results)]}
    keys = set().union(*(r.keys() for r in results)) if results else set()
    for k in sorted(keys):
        vals = [r.get(k) for r in results]
        if all(isinstance(v, list) for v in vals):
            merged[k] = [x for v in vals for x in v]
    outputs: dict[str, Artifact] = {}
    kinds = set().union(*(t["outputs"].keys() for t in task_results)) if task_results else set()
    for kind in sorted(kinds):
        arts = [Artifact.from_dict(t["outputs"][kind]) for t in task_results if kind in t["outputs"]]
        outputs[kind] = Artifact(kind, ",".join(a.ref for a in arts if a.ref), "",
                                 sha256_json([a.sha256 for a in arts]))
        merged.setdefault("artifacts", {})[kind] = [a.to_dict() for a in arts]
    metrics = {}
    for it, t in zip(items, task_results):
        label = ",".join(f"{k}={v}" for k, v in it.items())
        for k, v in t["metrics"].items():
            metrics[f"{k}[{label}]"] = v
    return StageOutput(outputs=outputs, result=merged, metrics=metrics)
