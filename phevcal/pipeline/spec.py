"""Pipeline definitions: a TOML file that lists stages in order, each with its parameters.

Format (see ``pipelines/paper.toml``)::

    [pipeline]
    name = "paper"                 # runs and reports are grouped by this name
    description = "..."

    [[stage]]
    name = "ingest"                # unique id of the step in this pipeline
    uses = "ingest"                # which stage it runs (phevcal.pipeline.stages.STAGES)
    needs = []                     # steps whose outputs it reads (hard: it cannot run without them)
    after = []                     # steps it runs after if they exist (soft, e.g. the report)
    [stage.params]                 # the stage's parameters: the options of its command,
    inputs = ["raw_data/*.parquet"]  # spelled with '_' for '-' (rate_hz -> --rate-hz)

Every parameter that changes a result is in the file; the runner hashes them with the
content hashes of the stage's inputs to decide whether the stage must run again.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from phevcal.errors import PhevcalError

_NAME_RE = re.compile(r"^[A-Za-z0-9_.\-]+$")


@dataclass(frozen=True)
class StepSpec:
    name: str
    uses: str
    params: dict
    needs: tuple[str, ...] = ()
    after: tuple[str, ...] = ()


@dataclass(frozen=True)
class PipelineSpec:
    name: str
    path: Path
    steps: tuple[StepSpec, ...]
    description: str = ""
    meta: dict = field(default_factory=dict)

    def step(self, name: str) -> StepSpec:
        for s in self.steps:
            if s.name == name:
                return s
        raise PhevcalError(f"pipeline '{self.name}' has no stage '{name}' "
                           f"(has {', '.join(s.name for s in self.steps)})",
                           file=self.path, fix="name one of the stages listed")

    def names(self) -> list[str]:
        return [s.name for s in self.steps]


def resolve_pipeline_path(ref: str) -> Path:
    """A path to a TOML file, or a bare name looked up as ``pipelines/<name>.toml``."""
    p = Path(ref)
    if p.is_file():
        return p
    cand = Path("pipelines") / f"{ref}.toml"
    if "/" not in ref and not ref.endswith(".toml") and cand.is_file():
        return cand
    raise PhevcalError("pipeline file not found", file=ref,
                       fix="pass a pipeline TOML such as pipelines/paper.toml or a name under pipelines/")


def load_pipeline(ref: str | Path) -> PipelineSpec:
    from phevcal.pipeline.stages import STAGES

    path = resolve_pipeline_path(str(ref))
    try:
        doc = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise PhevcalError(f"not valid TOML: {e}", file=path, fix="fix the TOML syntax") from None
    meta = doc.get("pipeline")
    if not isinstance(meta, dict) or "name" not in meta:
        raise PhevcalError("missing [pipeline] table with a 'name'", file=path, channel="pipeline.name",
                           fix="add [pipeline] name = \"...\" at the top")
    name = str(meta["name"])
    if not _NAME_RE.match(name):
        raise PhevcalError(f"pipeline name '{name}' has characters other than letters, digits, _ - .",
                           file=path, channel="pipeline.name", fix="rename the pipeline")
    unknown_top = set(doc) - {"pipeline", "stage"}
    if unknown_top:
        raise PhevcalError(f"unknown top-level tables {sorted(unknown_top)}", file=path,
                           fix="only [pipeline] and [[stage]] are allowed")
    raw_steps = doc.get("stage", [])
    if not isinstance(raw_steps, list) or not raw_steps:
        raise PhevcalError("no [[stage]] entries", file=path, channel="stage",
                           fix="add at least one [[stage]] with name and uses")
    steps: list[StepSpec] = []
    seen: set[str] = set()
    for i, st in enumerate(raw_steps):
        where = f"stage #{i + 1}"
        extra = set(st) - {"name", "uses", "needs", "after", "params"}
        if extra:
            raise PhevcalError(f"{where}: unknown keys {sorted(extra)}", file=path, channel="stage",
                               fix="allowed keys: name, uses, needs, after, params")
        sname = st.get("name")
        if not sname or not _NAME_RE.match(str(sname)):
            raise PhevcalError(f"{where}: missing or invalid 'name'", file=path, channel="stage.name",
                               fix="give each stage a unique name of letters, digits, _ - .")
        if sname in seen:
            raise PhevcalError(f"{where}: duplicate stage name '{sname}'", file=path, channel="stage.name",
                               fix="stage names must be unique")
        uses = st.get("uses", sname)
        if uses not in STAGES:
            raise PhevcalError(f"{where} '{sname}': unknown stage type '{uses}'", file=path,
                               channel="stage.uses", fix=f"use one of {', '.join(STAGES)}")
        for key in ("needs", "after"):
            for dep in st.get(key, []):
                if dep not in seen:
                    raise PhevcalError(f"stage '{sname}' {key} '{dep}', which is not an earlier stage",
                                       file=path, channel=f"stage.{key}",
                                       fix="list only stages declared above this one")
        params = st.get("params", {})
        if not isinstance(params, dict):
            raise PhevcalError(f"stage '{sname}': params must be a table", file=path,
                               channel="stage.params", fix="use [stage.params]")
        seen.add(sname)
        steps.append(StepSpec(name=sname, uses=uses, params=dict(params),
                              needs=tuple(st.get("needs", [])), after=tuple(st.get("after", []))))
    return PipelineSpec(name=name, path=path, steps=tuple(steps),
                        description=str(meta.get("description", "")), meta=dict(meta))
