"""Housekeeping: find artifacts no recorded run refers to, and compare two runs side by side."""

from __future__ import annotations

import json
import os
import shutil
import stat
import time
from pathlib import Path

from phevcal.errors import PhevcalError
from phevcal.paths import artifacts_root

# artifact kinds laid out as <root>/<kind>/<name>/v<N>/ and the pipeline's result records
VERSIONED = ("datasets", "plants", "agents")
STALE_TMP_S = 3600.0        # a leftover temporary dir of an interrupted write, older than this


def _candidates(root: Path) -> list[tuple[str, Path]]:
    out = []
    for kind in VERSIONED:
        for name in sorted((root / kind).glob("*")) if (root / kind).is_dir() else []:
            if name.is_dir():
                out += [(kind[:-1], v) for v in sorted(name.iterdir())
                        if v.is_dir() and v.name.startswith("v") and v.name[1:].isdigit()]
    res = root / "pipeline" / "results"
    if res.is_dir():
        out += [("stage-result", d) for d in sorted(res.iterdir()) if d.is_dir() and not d.name.startswith(".")]
    rep = root / "reports"
    if rep.is_dir():
        out += [("report", d) for d in sorted(rep.iterdir()) if d.is_dir() and not d.name.startswith(".")]
    return out


def _stale_tmp(root: Path) -> list[Path]:
    now = time.time()
    out = []
    for p in root.rglob(".*.tmp"):
        try:
            if now - p.stat().st_mtime > STALE_TMP_S:
                out.append(p)
        except FileNotFoundError:
            pass
    return out


def _created_plant(d: Path) -> bool:
    """A plant written by ``phevcal plant create``: that command records no run, so no run can name
    it; it is kept (its lineage.json says ``kind: physics-only``), never collected."""
    try:
        return json.loads((d / "lineage.json").read_text()).get("kind") == "physics-only"
    except (OSError, ValueError, AttributeError):
        return False


def _referenced(store) -> list[Path]:
    """Every path a recorded run wrote (artifacts, step outputs) or read (lineage).

    A step's output may stand for several directories with no single ``path``: the agents of a
    train-agent step (their paths, comma-separated in ``ref``), the outputs of a fan-out step
    (NAME@VERSION refs): each of them counts (``Artifact.paths``).
    """
    from phevcal.pipeline.stages import Artifact
    paths = set()
    for a in store.artifacts():
        paths.add(a["path"])
    for row in store._con.execute("SELECT path FROM lineage WHERE path IS NOT NULL"):
        paths.add(row[0])
    for r in store.list_runs():
        for o in ((r.get("params") or {}).get("outputs") or {}).values():
            if isinstance(o, dict) and (o.get("path") or o.get("ref")):
                try:
                    paths.update(Artifact.from_dict({"kind": "", "sha256": "", **o}).paths())
                except (KeyError, TypeError):
                    pass
    return [Path(p).resolve() for p in paths if p]


def _size(p: Path) -> int:
    return sum(f.stat().st_size for f in p.rglob("*") if f.is_file()) if p.is_dir() else p.stat().st_size


def _rm(p: Path) -> None:
    def onerror(func, path, exc):          # plant files are read-only by design
        os.chmod(path, stat.S_IWUSR | stat.S_IRUSR | stat.S_IXUSR)
        parent = os.path.dirname(path)
        os.chmod(parent, stat.S_IWUSR | stat.S_IRUSR | stat.S_IXUSR)
        func(path)
    if p.is_dir():
        for d, _, _ in os.walk(p):
            os.chmod(d, stat.S_IWUSR | stat.S_IRUSR | stat.S_IXUSR)
        shutil.rmtree(p, onerror=onerror)
    else:
        p.unlink()


def garbage(store, root: Path | None = None) -> dict:
    """What gc would remove: artifact directories that no run's artifacts, lineage or outputs name
    (plants written by ``phevcal plant create``, which records no run, are kept)."""
    root = Path(root or artifacts_root())
    if store.list_runs(status="running"):
        running = [r["id"] for r in store.list_runs(status="running")]
    else:
        running = []
    refs = _referenced(store)
    keep, remove = [], []
    for kind, d in _candidates(root):
        rd = d.resolve()
        used = any(r == rd or rd in r.parents or r in rd.parents and r != root.resolve() for r in refs) \
            or (kind == "plant" and _created_plant(d))
        (keep if used else remove).append({"kind": kind, "path": str(d), "bytes": _size(d)})
    for t in _stale_tmp(root):
        remove.append({"kind": "temporary", "path": str(t), "bytes": _size(t)})
    return {"root": str(root), "remove": remove, "keep": keep, "running_runs": running,
            "bytes_freed": sum(x["bytes"] for x in remove)}


def collect_garbage(store, root=None, dry_run: bool = True) -> dict:
    g = garbage(store, root)
    if g["running_runs"] and not dry_run:
        raise PhevcalError(f"runs {g['running_runs']} are still marked running: an artifact they are "
                           "writing could look unreferenced", file=store.path,
                           fix="wait for them to finish (or, if they died, rerun the pipeline so they are "
                               "superseded), then run gc again; --dry-run shows what would go")
    if not dry_run:
        for x in g["remove"]:
            _rm(Path(x["path"]))
    g["dry_run"] = dry_run
    return g


# ------------------------------------------------------------------------------ compare
def _run_metrics(store, run: dict) -> dict[str, float]:
    """Scalar metrics of a run; for a pipeline run, those of every step run (prefixed by step)."""
    out = {m["key"]: m["value"] for m in run.get("metrics") or [] if m.get("step") is None}
    if run["stage"] != "pipeline":
        out.update(_result_metrics(run))
    if run["stage"] == "pipeline":
        for name, s in ((run.get("params") or {}).get("steps") or {}).items():
            if s.get("run_id"):
                try:
                    sub = store.get_run(s["run_id"])
                except PhevcalError:
                    continue
                for k, v in _run_metrics(store, sub).items():
                    out[f"{name}.{k}"] = v
                out.update({f"{name}.{k}": v for k, v in _result_metrics(sub).items()})
    return out


def _result_metrics(run: dict) -> dict[str, float]:
    """Headline numbers from a step's result document: Table 2 / Table 5 records."""
    import json
    rp = (run.get("params") or {}).get("result_path")
    if not rp or not Path(rp).exists():
        return {}
    try:
        res = json.loads(Path(rp).read_text())
    except (OSError, ValueError):
        return {}
    out = {}
    for r in res.get("comparison") or []:
        if isinstance(r, dict) and r.get("split") == "test":
            unit = r.get("unit", "")
            out[f"{r.get('target')}/{r.get('model')}/{r.get('mode')} mae [{unit}]"] = r.get("mae")
    for r in res.get("results") or []:
        if isinstance(r, dict):
            lab = f"{r.get('strategy')}/{r.get('cycle')}" + (f"/seed{r['seed']}" if r.get("seed") is not None else "") \
                + (f"/d{r['disturbance_pct']}" if r.get("disturbance_pct") else "") \
                + (f"/tau{r['tau']}" if r.get("tau") is not None else "")
            for k in ("corrected_fuel_l_per_100km", "final_soc_frac", "fuel_l"):
                if r.get(k) is not None:
                    out[f"{lab} {k}"] = r[k]
    return out


def _plant_metrics(ref: str) -> tuple[dict, dict]:
    import json

    from phevcal import refs
    p = refs.resolve("plants", ref)
    m = p / "metrics.json"
    out = {}
    if m.exists():
        doc = json.loads(m.read_text())
        for r in doc.get("comparison", []) if isinstance(doc, dict) else []:
            if isinstance(r, dict):
                out[f"{r.get('target')}/{r.get('model')}/{r.get('mode')}/{r.get('split')} mae [{r.get('unit', '')}]"] = r.get("mae")
        if isinstance(doc, dict):
            out.update({k: v for k, v in doc.items() if isinstance(v, (int, float)) and not isinstance(v, bool)})
    return {"id": ref, "stage": "plant", "path": str(p)}, out


def compare_runs(store, a: str, b: str) -> dict:
    """Metrics of two runs (or two plant versions, given as plant:NAME@vN) side by side, each with the
    unit its name carries (``phevcal.report.compare.unit_of``)."""
    from phevcal.report.compare import unit_of
    def load(x):
        if str(x).startswith("plant:"):
            return _plant_metrics(str(x)[6:])
        run = store.get_run(x)
        return ({"id": run["id"], "stage": run["stage"], "status": run["status"],
                 "pipeline": (run.get("params") or {}).get("pipeline")}, _run_metrics(store, run))
    (ia, ma), (ib, mb) = load(a), load(b)
    rows = []
    for k in sorted(set(ma) | set(mb)):
        va, vb = ma.get(k), mb.get(k)
        diff = None if va is None or vb is None else vb - va
        rel = None if diff is None or not va else 100.0 * diff / abs(va)
        rows.append({"metric": k, "unit": unit_of(k), "a": va, "b": vb, "diff": diff, "diff_pct": rel})
    return {"a": ia, "b": ib, "metrics": rows}
