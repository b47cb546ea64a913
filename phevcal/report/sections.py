"""The report's sections. Each is built from ReportData only; it is *filled* when its data exists,
and otherwise says plainly which stage has not produced it yet. Every table header carries the
unit; every figure carries the data and plant version it came from."""

from __future__ import annotations

import html
import json
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from phevcal.report import figures as F
from phevcal.report.data import ReportData, StepData


@dataclass
class Figure:
    name: str           # file stem of the PNG
    png: bytes
    caption: str


@dataclass
class Section:
    id: str
    title: str
    filled: bool = False
    missing: str = ""
    html: list[str] = field(default_factory=list)
    figures: list[Figure] = field(default_factory=list)
    source: str = ""          # which data and plant version the section's figures came from


# ------------------------------------------------------------------------------ helpers
def esc(x) -> str:
    return html.escape(str(x))


def fmt(v, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        if not np.isfinite(v):
            return "–"
        a = abs(float(v))
        if a != 0 and (a < 10 ** -(digits) or a >= 1e6):
            return f"{v:.{digits}g}"
        return f"{v:.{digits}f}" if a < 100 else f"{v:.1f}"
    return esc(v)


def table(headers: list[str], rows: list[list], cls: str = "") -> str:
    h = "".join(f"<th>{esc(c)}</th>" for c in headers)
    body = "".join("<tr>" + "".join(f"<td>{c if isinstance(c, _Raw) else fmt(c)}</td>" for c in r) + "</tr>"
                   for r in rows)
    return f'<table class="{cls}"><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>'


class _Raw(str):
    """Already-escaped HTML for a table cell."""


def provenance(step: StepData, data: ReportData) -> str:
    """Which data and plant version a figure came from (from the run's lineage and outputs)."""
    parts = []
    seen = set()
    for ln in step.inputs():
        kind = ln.get("kind")
        if kind in ("dataset", "plant", "agents") and ln.get("path"):
            ref = _short_ref(ln["path"])
            key = (kind, ref)
            if key not in seen:
                seen.add(key)
                parts.append(f"{kind} {ref} (sha {str(ln.get('artifact_sha256') or '')[:10]})")
    for kind, a in step.outputs().items():
        if kind in ("dataset", "plant") and a.get("ref"):
            parts.append(f"wrote {kind} {a['ref']} (sha {str(a.get('sha256', ''))[:10]})")
    if not any(p.startswith(("plant", "wrote plant")) for p in parts):
        pl = (step.result or {}).get("plant")
        if isinstance(pl, dict) and pl.get("name"):
            parts.append(f"plant {pl['name']}@v{str(pl.get('version', '?')).lstrip('v')}")
        elif isinstance(pl, str):
            parts.append(f"plant {pl}")
    src = "; ".join(parts) if parts else "inputs: see run lineage"
    return f"{src}; run {step.run_id} ({step.stage}, step '{step.name}' of pipeline '{data.pipeline}')"


def _short_ref(path: str) -> str:
    p = Path(path)
    if p.name.startswith("v") and p.name[1:].isdigit():
        return f"{p.parent.name}@{p.name}"
    return p.name or str(path)


STEP_STATUS = {"finished": "ran in this pipeline run", "cached": "unchanged: outputs of an earlier run reused",
               "failed": "failed", "interrupted": "interrupted (Ctrl-C / SIGTERM)", "running": "still running",
               "killed": "did not finish: its process was killed", "pending": "not reached yet",
               "not_run": "did not run: the pipeline run ended before it", "not_reached": "did not run: not reached",
               "not_available": "not available (its command is not built)", "blocked": "blocked: an upstream "
               "stage has no outputs", "excluded": "left out (--only)"}


def not_yet(sec: Section, stage: str, data: ReportData, what: str = "") -> Section:
    steps = data.by_stage(stage)
    if not steps:
        why = f"this pipeline has no '{stage}' stage"
    else:
        st = steps[0]
        why = {"not_available": f"'phevcal {stage}' is not built yet",
               "blocked": "an upstream stage has no outputs",
               "failed": f"the '{st.name}' stage failed (run {st.run_id})",
               "not_reached": "the pipeline stopped before this stage",
               "excluded": "the stage was left out (--only)",
               "interrupted": f"the '{st.name}' stage was interrupted (run {st.run_id})",
               "running": f"the '{st.name}' stage is still running (run {st.run_id})",
               "killed": f"the '{st.name}' stage's process was killed before it finished (run {st.run_id})",
               "pending": "the pipeline run has not reached this stage yet",
               "not_run": "the pipeline run ended before this stage ran",
               "finished": f"the result document of run {st.run_id} is missing",
               "cached": f"the result document of run {st.run_id} is missing"}.get(st.status or "",
                                                                                  f"status: {st.status}")
    sec.missing = f"No data yet: {why}.{(' ' + what) if what else ''}"
    return sec


def _records(result: dict | None, key: str) -> list[dict]:
    v = (result or {}).get(key)
    return [r for r in v if isinstance(r, dict)] if isinstance(v, list) else []


def _unit(rec: dict, default: str = "") -> str:
    return str(rec.get("unit") or default)


# ------------------------------------------------------------------------------ 1. dataset
def dataset_section(data: ReportData) -> Section:
    sec = Section("dataset", "Dataset summary")
    st = data.first_ok("ingest")
    if st is None:
        return not_yet(sec, "ingest", data)
    r = st.result
    tests = _records(r, "tests")
    sec.html.append(f"<p>Dataset <b>{esc(r.get('name'))}@v{esc(r.get('version'))}</b>, content hash "
                    f"<code>{esc(str(r.get('hash', ''))[:16])}</code>, {len(tests)} tests, "
                    f"resampled to {fmt(r.get('rate_hz'), 1)} Hz.</p>")
    rows = [[t.get("id"), t.get("cycle") or "–", t.get("repetitions"), t.get("duration_s"),
             t.get("distance_km"), t.get("fuel_l"), t.get("fuel_l_per_100km"), len(t.get("warnings") or [])]
            for t in tests]
    sec.html.append(table(["test", "cycle", "repetitions [-]", "duration [s]", "distance [km]", "fuel [L]",
                           "fuel economy [L/100 km]", "warnings [count]"], rows))
    if tests:
        prov = provenance(st, data) + f"; dataset {r.get('name')}@v{r.get('version')}"
        sec.source = sec.source or prov
        sec.figures.append(Figure("dataset_fuel", F.bars(
            [str(t.get("id"))[:28] for t in tests],
            {"fuel economy": [t.get("fuel_l_per_100km") for t in tests]},
            ylabel="fuel economy [L/100 km]", title="Measured fuel economy per test", provenance=prov),
            "Measured fuel economy of every test of the dataset (tests without a fuel channel are blank)."))
    sec.filled = bool(tests)
    if not tests:
        sec.missing = "The ingest run recorded no tests."
    return sec


# ------------------------------------------------------------------------------ 2. Fig. 8
def features_section(data: ReportData) -> Section:
    sec = Section("features", "Feature selection (Fig. 8)")
    steps = [s for s in data.by_stage("select-features") if s.ok]
    if not steps:
        return not_yet(sec, "select-features", data)
    for st in steps:
        for r in _selections(st.result):
            target = r.get("target", st.name)
            prov = provenance(st, data)
            sec.source = sec.source or prov
            tab = _records(r, "table")
            itype = r.get("importance_type", "gain")
            sec.html.append(f"<h3>{esc(target)} residual</h3>")
            sec.html.append(f"<p>Selected ({len(r.get('selected') or [])}): <b>{esc(', '.join(r.get('selected') or []))}</b>. "
                            f"Ranked by XGBoost <i>{esc(itype)}</i>; Pearson threshold |ρ| &gt; "
                            f"{fmt(r.get('corr_threshold'), 2)} [-]. Paper's selection: "
                            f"{esc(', '.join(r.get('paper') or []) or '–')}.</p>")
            ag = r.get("agreement") or {}
            if ag:
                sec.html.append("<p>Agreement with the paper: " + esc(", ".join(
                    f"{k}: {v}" for k, v in ag.items() if not isinstance(v, (list, dict)))) + "</p>")
            if tab:
                name_key = "channel" if "channel" in tab[0] else ("feature" if "feature" in tab[0] else None)
                names = [str(x.get(name_key, "?")) for x in tab]
                types = [t for t in ("weight", "gain", "cover") if t in tab[0]]
                sec.html.append(table(["channel"] + [f"{t} [-, normalised]" for t in types],
                                      [[n] + [x.get(t) for t in types] for n, x in zip(names, tab)]))
                sec.figures.append(Figure(f"fig8a_{target}", F.hbars(
                    names, {t: [x.get(t) or 0.0 for x in tab] for t in types},
                    xlabel="normalised XGBoost importance [-]",
                    title=f"Fig. 8(a) XGBoost importance, {target} residual", provenance=prov),
                    f"Fig. 8(a): importance of every candidate channel for the {target} residual."))
            for tag, key, title in (("b", "corr_before", "before pruning"), ("d", "corr_after", "after pruning")):
                cm = r.get(key) or {}
                if cm.get("channels"):
                    sec.figures.append(Figure(f"fig8{tag}_{target}", F.heatmap(
                        cm["channels"], cm["matrix"], title=f"Fig. 8({tag}) Pearson correlation {title}, {target}",
                        provenance=prov), f"Fig. 8({tag}): Pearson correlation of the candidates {title}."))
            dc = _records(r, "dropped_correlated")
            if dc:
                sec.html.append(table(["dropped channel", "because of", "ρ [-]"],
                                      [[d.get("channel"), d.get("because_of"), d.get("rho")] for d in dc]))
            sec.filled = True
    if not sec.filled:
        sec.missing = "The select-features runs carry no selection table."
    return sec


def _selections(result: dict) -> list[dict]:
    if "table" in result or "selected" in result:
        return [result]
    for k in ("selections", "targets", "results", "fan_out"):
        v = result.get(k)
        if isinstance(v, list):
            out = []
            for x in v:
                x = x.get("result", x) if isinstance(x, dict) else x
                if isinstance(x, dict) and ("table" in x or "selected" in x):
                    out.append(x)
            if out:
                return out
        if isinstance(v, dict):
            return [x for x in v.values() if isinstance(x, dict)]
    return []


# ------------------------------------------------------------------------------ 3. Table 2
MODEL_ORDER = ["dynamic", "quasi_static", "average", "physics", "svm", "mlp", "rnn", "lstm"]


def residual_section(data: ReportData) -> Section:
    sec = Section("residual", "Residual models (Table 2, Fig. 13-15)")
    st = data.first_ok("fit-residual")
    if st is None:
        return not_yet(sec, "fit-residual", data)
    recs = _records(st.result, "comparison")
    if not recs:
        sec.missing = "The fit-residual run carries no comparison table."
        return sec
    prov = provenance(st, data)
    sec.source = sec.source or prov
    pl = st.result.get("plant")
    if isinstance(pl, dict):
        sec.html.append(f"<p>Plant written: <b>{esc(pl.get('name'))}@v{esc(str(pl.get('version')).lstrip('v'))}</b>.</p>")
    ch = st.result.get("coolant_heat") or {}
    v = ch.get("validation_coolant_mae")
    if v:
        how = ("the corrected fuel (its fuel correction heats the next step's coolant; thermal group re-fitted, "
               "free-running rows run coupled)" if ch.get("used") == "corrected" else "the physics' own fuel")
        sec.html.append(f"<p>Coolant heated by {esc(how)} -- chosen ({esc(ch.get('mode'))}) on the free-running "
                        f"validation coolant MAE: {v['corrected']:.3f} °C heated by the corrected fuel, "
                        f"{v['physics']:.3f} °C by the physics' own. Physics rows: the calibrated physics.</p>")
    for target in sorted({r.get("target") for r in recs}):
        for split in ("test", "validation", "train"):
            rs = [r for r in recs if r.get("target") == target and r.get("split") == split]
            if not rs:
                continue
            unit = _unit(rs[0])
            modes = [m for m in ("one_step", "free_run") if any(r.get("mode") == m for r in rs)]
            models = sorted({r.get("model") for r in rs},
                            key=lambda m: MODEL_ORDER.index(m) if m in MODEL_ORDER else 99)
            rows = []
            for m in models:
                row = [m]
                for mode in modes:
                    r = next((x for x in rs if x.get("model") == m and x.get("mode") == mode), {})
                    row += [r.get("mae"), r.get("mse"), r.get("mre")]
                rows.append(row)
            heads = ["model"]
            for mode in modes:
                heads += [f"{mode} MAE [{unit}]", f"{mode} MSE [{unit}²]", f"{mode} MRE [-]"]
            sec.html.append(f"<h3>{esc(target)} — {esc(split)} split (Table 2 form)</h3>")
            sec.html.append(table(heads, rows))
            if split == "test":
                series = {mode: [next((x.get("mae") for x in rs if x.get("model") == m and x.get("mode") == mode), None)
                                 for m in models] for mode in modes}
                fig_no = "13" if target == "coolant" else "14"
                sec.figures.append(Figure(f"fig{fig_no}_mae_{target}", F.bars(
                    models, series, ylabel=f"MAE [{unit}]",
                    title=f"Fig. {fig_no}: {target} MAE by model (test split, both modes)", provenance=prov),
                    f"Fig. {fig_no}: mean absolute error of the {target} models on the held-out test tests, "
                    "one step ahead (measured residual history) and free-running (own past predictions)."))
    stage_figs = embedded_figures(st, "fit-residual", prov)
    sec.figures.extend(stage_figs)
    if not any("15" in f.name for f in stage_figs):
        sec.html.append("<p class='note'>Fig. 15 (simulated vs measured traces): the fit-residual run "
                        "recorded no trace figure.</p>")
    sec.filled = True
    return sec


def embedded_figures(st: StepData, stage: str, prov: str) -> list[Figure]:
    """PNG figures a stage drew itself and recorded in its result (``figures``: paths)."""
    out = []
    for p in (st.result or {}).get("figures") or []:
        p = Path(str(p))
        if p.suffix.lower() == ".png" and p.exists():
            png = p.read_bytes()
            if png[:8] == b"\x89PNG\r\n\x1a\n":
                out.append(Figure(f"{stage}_{p.stem}", png,
                                  f"{p.stem.replace('_', ' ')} — drawn by 'phevcal {stage}' ({prov})"))
    return out


# ------------------------------------------------------------------------------ 4. diagnosis
def diagnosis_section(data: ReportData) -> Section:
    sec = Section("diagnosis", "Diagnosis: traced effects, error before and after")
    st = data.first_ok("diagnose")
    if st is None:
        return not_yet(sec, "diagnose", data)
    effects = _records(st.result, "effects")
    errors = _records(st.result, "errors")
    prov = provenance(st, data)
    sec.source = sec.source or prov
    if effects:
        rows = []
        for e in effects:
            for t in e.get("terms") or [{}]:
                rows.append([e.get("target"), e.get("name"), e.get("statement"), t.get("signal"), t.get("form"),
                             t.get("coef"), t.get("ci_low"), t.get("ci_high"), t.get("unit")])
        sec.html.append(table(["target", "effect", "statement", "signal", "form", "coefficient",
                               "CI low", "CI high", "unit of coefficient"], rows))
    else:
        sec.html.append("<p>No effect was traced (no candidate explained enough held-out residual variance).</p>")
    if errors:
        rows = [[r.get("target"), r.get("test"), r.get("model"), r.get("stage"), r.get("mae"), r.get("mse"),
                 r.get("mre"), r.get("unit")] for r in errors]
        sec.html.append(table(["target", "test", "model", "before/after", "MAE", "MSE", "MRE [-]", "unit of MAE"], rows))
        for target in sorted({r.get("target") for r in errors}):
            rs = [r for r in errors if r.get("target") == target]
            tests = sorted({str(r.get("test")) for r in rs})
            series = {}
            for model in sorted({r.get("model") for r in rs}):
                for stage in ("before", "after"):
                    vals = [next((r.get("mae") for r in rs if str(r.get("test")) == t and r.get("model") == model
                                  and r.get("stage") == stage), None) for t in tests]
                    if any(v is not None for v in vals):
                        series[f"{model} {stage}"] = vals
            sec.figures.append(Figure(f"diagnosis_mae_{target}", F.bars(
                tests, series, ylabel=f"MAE [{_unit(rs[0])}]", title=f"{target}: error before/after the traced effects",
                provenance=prov), f"Held-out error of the {target} model before and after the diagnosis."))
    pl = st.outputs().get("plant")
    if pl:
        sec.html.append(f"<p>New plant version: <b>{esc(pl.get('ref'))}</b>.</p>")
    sec.filled = bool(effects or errors)
    if not sec.filled:
        sec.missing = "The diagnose run carries neither effects nor errors."
    return sec


# ------------------------------------------------------------------------------ 5. Fig. 16
ALGO_DEFAULT = "td3"        # a train-agent run without params["algo"] is the paper's TD3


def learning_section(data: ReportData) -> Section:
    """Fig. 16: one curve per strategy + algorithm (mean over seeds, min-max band), from the pipeline's
    train-agent steps and every finished train-agent run in the store (``phevcal train-agent --algo``),
    each training run counted once."""
    sec = Section("learning", "Learning curves (Fig. 16)")
    steps = [s for s in data.by_stage("train-agent") if s.ok]
    runs = learning_runs(data)
    if not runs:
        if not steps and not data.extra_runs.get("train-agent"):
            return not_yet(sec, "train-agent", data)
        sec.missing = "The train-agent runs recorded no per-episode returns."
        return sec
    groups = group_learning_runs(runs)
    st0 = steps[0] if steps else None
    prov = provenance(st0, data) if st0 is not None else "train-agent runs of the tracking store"
    plants = sorted({r["plant"] for r in runs if r.get("plant")})
    if plants:
        prov += f"; plant {', '.join(plants)}"
    sec.source = sec.source or prov
    sec.figures.append(Figure("fig16_learning", F.learning_curves(
        {lab: [r["points"] for r in g] for lab, g in groups.items()}, ylabel="episode return [-]",
        title="Fig. 16: episode return over training (mean, min-max over seeds)", provenance=prov),
        "Fig. 16: return of each training episode, one line per strategy and algorithm; the band spans the seeds."))
    rows = []
    for lab, g in groups.items():
        finals = [r["points"][-1][1] for r in g if r["points"]]
        rows.append([lab, g[0]["strategy"], g[0]["algo"], ", ".join(sorted({fmt(r["tau"], 2) for r in g})),
                     len(g), ", ".join(str(r["seed"]) for r in g), max(len(r["points"]) for r in g),
                     _pm(*_mean_sd(finals)), ", ".join(sorted({r["source"] for r in g}))])
    sec.html.append(table(["curve", "strategy", "algorithm", "τ [-]", "seeds [count]", "seeds", "episodes [count]",
                           "final return, mean ± sd over seeds [-]", "from"], rows))
    sec.filled = True
    return sec


def learning_runs(data: ReportData) -> list[dict]:
    """Every training run with a learning curve: {strategy, algo, tau, seed, plant, path, source, points}."""
    out: list[dict] = []
    seen: set[str] = set()

    def add(rec):
        key = rec.get("path") or f"{rec['source']}#{len(out)}"
        if key in seen:
            return
        seen.add(key)
        out.append(rec)
    for st in data.by_stage("train-agent"):
        if st.ok:
            for rec in _step_curves(st):
                add(rec)
    for run in data.extra_runs.get("train-agent") or []:
        p = run.get("params") or {}
        pts = sorted((int(m["step"]), float(m["value"])) for m in run.get("metrics") or []
                     if m.get("key") == "return" and m.get("step") is not None and m.get("value") is not None)
        if not pts:
            continue
        art = next((a for a in run.get("artifacts") or [] if a.get("kind") == "agent"), None)
        plant = p.get("plant") if isinstance(p.get("plant"), dict) else {}
        add({"strategy": p.get("strategy") or "rl-ecms", "algo": p.get("algo") or ALGO_DEFAULT, "tau": p.get("tau"),
             "seed": p.get("seed"), "plant": plant.get("ref"), "path": art.get("path") if art else None,
             "source": f"train-agent run {run['id']}", "points": pts, "episodes": p.get("episodes") or len(pts),
             "order": run["id"]})
    return out


def group_learning_runs(runs: list[dict]) -> dict[str, list[dict]]:
    """Curves grouped by strategy + algorithm; τ, the episode budget and the plant join the key (and the
    label) where runs of the same strategy and algorithm differ in them, so that no curve averages
    different problems; within a group the newest run of each seed counts."""
    by_sa = defaultdict(list)
    for r in runs:
        by_sa[(r["strategy"], r["algo"])].append(r)
    groups: dict[str, list[dict]] = {}
    for (strat, algo), rs in by_sa.items():
        vary = [k for k in ("tau", "episodes", "plant") if len({r.get(k) for r in rs}) > 1]
        for r in sorted(rs, key=lambda x: x.get("order") or 0):       # oldest first: a rerun replaces its seed
            lab = f"{strat} {algo.upper()}"
            for k in vary:
                v = r.get(k)
                if k == "tau" and isinstance(v, (int, float)):
                    lab += f" τ={float(v):g}"
                elif k == "episodes":
                    lab += f", {v} episodes"
                else:
                    lab += f", {k} {v}"
            g = groups.setdefault(lab, [])
            g[:] = [x for x in g if x.get("seed") is None or x.get("seed") != r.get("seed")] + [r]
    for g in groups.values():
        g.sort(key=lambda r: (r.get("seed") is None, r.get("seed") if isinstance(r.get("seed"), int) else 0))
    return groups


def _step_curves(st: StepData) -> list[dict]:
    """The learning curves of a pipeline train-agent step: its agents' curves (fan-out aware), else its
    stepped metrics (``return[seed=0]``)."""
    out = []
    res = st.result or {}
    items = res.get("fan_out") or [{"result": res}]
    plant = None
    for ln in st.inputs():
        if ln.get("kind") == "plant" and ln.get("path"):
            plant = _short_ref(ln["path"])
    for it in items:
        r = it.get("result", it)
        for ag in (r.get("agents") if isinstance(r.get("agents"), list) else [r]):
            if not isinstance(ag, dict):
                continue
            lc = ag.get("learning_curve") or ag.get("curve") or ag.get("returns")
            if isinstance(lc, list) and lc:
                if isinstance(lc[0], dict):
                    pts = [(int(x.get("episode", i)), float(x.get("return", x.get("episode_return", np.nan))))
                           for i, x in enumerate(lc)]
                else:
                    pts = [(i, float(v)) for i, v in enumerate(lc)]
                cfg = ag.get("config") or {}
                out.append({"strategy": ag.get("strategy") or cfg.get("strategy") or "rl-ecms",
                            "algo": ag.get("algo") or cfg.get("algo") or ALGO_DEFAULT,
                            "tau": ag.get("tau", cfg.get("tau")), "seed": cfg.get("seed", ag.get("seed")),
                            "plant": plant or ((r.get("plant") or {}).get("ref") if isinstance(r.get("plant"), dict)
                                               else None),
                            "path": ag.get("path"), "source": f"step '{st.name}'", "points": pts,
                            "episodes": cfg.get("episodes") or len(pts), "order": st.run_id or 0})
    if out:
        return out
    for key, pts in st.metric_series().items():
        if "return" in key and not key.startswith("eval_"):
            label = key.split("[", 1)[1].rstrip("]") if "[" in key else ""
            seed = label.split("seed=", 1)[1].split(",")[0] if "seed=" in label else label or None
            strat = "rl-ecms" if "rl-ecms" in st.name else ("rl" if "rl" in st.name else st.name)
            out.append({"strategy": strat, "algo": ALGO_DEFAULT, "tau": None, "seed": seed, "plant": plant,
                        "path": None, "source": f"step '{st.name}'", "points": sorted(pts),
                        "episodes": len(pts), "order": st.run_id or 0})
    return out


# ------------------------------------------------------------------------------ evaluate helpers
def _eval_records(data: ReportData, kind: str | None = None) -> list[tuple[StepData, dict]]:
    """Evaluation records; ``kind``: 'comparison' (Table 5), 'tau' (Table 4), 'disturbance' (Table 6).

    A step whose records hold more than one tau is a tau sweep; one with any disturbance level
    above 0 is a disturbance test (its 0 % records are its reference); the others compare
    strategies.
    """
    out = []
    for st in data.by_stage("evaluate"):
        if not st.ok:
            continue
        recs = _records(st.result, "results")
        dist = any((r.get("disturbance_pct") or 0) > 0 for r in recs)
        taus = {float(r["tau"]) for r in recs if r.get("tau") is not None}
        k = "disturbance" if dist else ("tau" if len(taus) > 1 else "comparison")
        if kind is None or kind == k:
            out += [(st, r) for r in recs]
    return out


def _unique_steps(recs) -> list[StepData]:
    out = []
    for st, _ in recs:
        if not any(st is x for x in out):
            out.append(st)
    return out


def _mean_sd(vals):
    v = [float(x) for x in vals if x is not None]
    if not v:
        return None, None
    return float(np.mean(v)), (float(np.std(v, ddof=1)) if len(v) > 1 else None)


def _pm(m, s, d=3):
    if m is None:
        return "–"
    if float(m).is_integer() and (s is None or float(s).is_integer()) and abs(m) < 1e6 and d == 3:
        return _Raw(str(int(m)) + (f" ± {int(s)}" if s else ""))    # counts stay counts
    return _Raw(fmt(m, d) + (f" ± {fmt(s, d)}" if s is not None else ""))


TABLE5 = [("final_soc_frac", "final SOC [-]"), ("fuel_l", "fuel [L]"), ("fuel_l_per_100km", "fuel economy [L/100 km]"),
          ("corrected_fuel_l_per_100km", "SOC-corrected fuel economy [L/100 km]"),
          ("engine_starts", "engine starts [count]"),
          ("electric_energy_kwh_per_100km", "electric energy [kWh/100 km]"),
          ("unmet_demand_steps", "unmet-demand steps [count]"), ("limit_violation_steps", "limit-violation steps [count]")]


def comparison_rows(recs: list[dict]) -> tuple[list[str], list[list]]:
    """Table 5: one row per strategy, mean ± sd over seeds, plus savings vs rule-based and ratio to DP."""
    by = defaultdict(list)
    for r in recs:
        by[(r.get("strategy"), r.get("cycle"))].append(r)
    cols = [c for c in TABLE5 if any(c[0] in r for r in recs)]
    ref_rb = next((_mean_sd([x.get("corrected_fuel_l_per_100km") for x in v])[0]
                   for (s, _), v in by.items() if s in ("rb", "rule-based", "rule_based")), None)
    ref_dp = next((_mean_sd([x.get("corrected_fuel_l_per_100km") for x in v])[0]
                   for (s, _), v in by.items() if s == "dp"), None)
    heads = ["strategy", "cycle", "seeds [count]"] + [lab for _, lab in cols] + \
        ["saving vs rule-based [%]", "ratio to DP [-]"]
    rows = []
    for (s, cyc), v in by.items():
        row = [s, cyc, len([x for x in v if x.get("seed") is not None]) or "–"]
        for k, _ in cols:
            m, sd = _mean_sd([x.get(k) for x in v])
            row.append(_pm(m, sd))
        cf = _mean_sd([x.get("corrected_fuel_l_per_100km") for x in v])[0]
        row.append(None if (cf is None or not ref_rb) else 100.0 * (ref_rb - cf) / ref_rb)
        row.append(None if (cf is None or not ref_dp) else cf / ref_dp)
        rows.append(row)
    return heads, rows


# ------------------------------------------------------------------------------ 6. Table 4
def tau_section(data: ReportData) -> Section:
    sec = Section("tau", "Reward coefficient τ sweep (Table 4, Fig. 17)")
    recs = [(st, r) for st, r in _eval_records(data, "tau") if r.get("tau") is not None]
    if not recs:
        return not_yet(sec, "evaluate", data, "The τ sweep needs evaluation records that carry 'tau'.")
    st0 = recs[0][0]
    by = defaultdict(list)
    for _, r in recs:
        by[float(r["tau"])].append(r)
    taus = sorted(by)
    cols = [("final_soc_frac", "final SOC [-]"), ("fuel_l", "fuel [L]"),
            ("corrected_fuel_l_per_100km", "SOC-corrected fuel economy [L/100 km]")]
    rows = [[t] + [_pm(*_mean_sd([x.get(k) for x in by[t]])) for k, _ in cols] for t in taus]
    sec.html.append(table(["τ [-]"] + [lab for _, lab in cols], rows))
    prov = provenance(st0, data)
    sec.source = sec.source or prov
    sec.figures.append(Figure("fig17_tau", F.lines(
        {"SOC-corrected fuel economy": (taus, [_mean_sd([x.get("corrected_fuel_l_per_100km") for x in by[t]])[0] for t in taus])},
        xlabel="τ [-]", ylabel="SOC-corrected fuel economy [L/100 km]", title="Fig. 17 / Table 4: τ sweep",
        provenance=prov, markers=True), "Corrected fuel economy of the RL-ECMS agent trained with each τ."))
    sec.figures.append(Figure("fig17_tau_soc", F.lines(
        {"final SOC": (taus, [_mean_sd([x.get("final_soc_frac") for x in by[t]])[0] for t in taus])},
        xlabel="τ [-]", ylabel="final SOC [-]", title="Fig. 17: final SOC vs τ", provenance=prov, markers=True),
        "Final SOC of the RL-ECMS agent trained with each τ."))
    sec.filled = True
    return sec


# ------------------------------------------------------------------------------ 7. Table 5
def comparison_section(data: ReportData) -> Section:
    sec = Section("comparison", "Strategy comparison (Table 5, Fig. 18)")
    recs = _eval_records(data, "comparison")
    if not recs:
        return not_yet(sec, "evaluate", data)
    st0 = recs[0][0]
    heads, rows = comparison_rows([r for _, r in recs])
    sec.html.append(table(heads, rows))
    target = ((st0.result or {}).get("meta") or {}).get("soc_target_frac")
    if target is not None:
        off = sorted({f"{r.get('strategy')}" for _, r in recs
                      if r.get("final_soc_frac") is not None and abs(r["final_soc_frac"] - target) > 0.05})
        if off:
            sec.html.append(f"<p class='missing'>Charge not sustained by {esc(', '.join(off))}: final SOC more "
                            f"than 0.05 from the target {fmt(target)} [-]. Their SOC-corrected fuel economy "
                            "extrapolates the correction far from the target and is not comparable with the "
                            "charge-sustaining strategies.</p>")
    trajs = []
    for st in _unique_steps(recs):
        trajs += [t for t in trajectory_records(st.result) if not (t.get("disturbance_pct") or 0) > 0]
    prov = provenance(st0, data)
    sec.source = sec.source or prov
    panels = fig18_panels(trajs)
    if panels:
        sec.figures.append(Figure("fig18_trajectories", F.trajectories(
            panels, title="Fig. 18: trajectories on the evaluation cycle", provenance=prov),
            "Fig. 18: speed, SOC, coolant, fuel rate, equivalence factor λ (only the strategies that have one: "
            "ECMS, A-ECMS, RL-ECMS) and component powers of every strategy, per plant step over the whole cycle."))
        lam = [lab for ylab, lines_ in panels if ylab.startswith("equivalence") for lab in lines_]
        sec.html.append(f"<p class='note'>Equivalence factor drawn for: {esc(', '.join(lam) or 'no strategy')}"
                        " (DP, rule-based and conventional RL have none).</p>")
    else:
        sec.html.append("<p class='note'>Fig. 18 (trajectories): the evaluate run recorded no traces "
                        "(run evaluate with --traces).</p>")
    sec.filled = True
    return sec


FIG18_CHANNELS = [("veh_speed_mps", "speed [m/s]"), ("soc_frac", "SOC [-]"), ("coolant_temp_c", "coolant [°C]"),
                  ("fuel_rate_gps", "fuel rate [g/s]"), ("lambda", "equivalence factor λ [-]"),
                  ("eng_power_kw", "engine power [kW]"), ("mot_power_kw", "motor power [kW]"),
                  ("gen_power_kw", "generator power [kW]"), ("bat_power_kw", "battery power [kW]")]
LAMBDA_STRATEGIES = ("ecms", "a-ecms", "rl-ecms")      # strategies whose decision is an equivalence factor


def fig18_panels(trajs: list[dict]) -> list[tuple[str, dict[str, tuple[list, list]]]]:
    """The Fig. 18 panels: [(y label, {run label: (time_s, values)})]. The speed is drawn once (the
    cycle is the same for every run); λ only for ECMS, A-ECMS and RL-ECMS; a series is drawn only
    when it has a value for every time step (never against a shortened time axis)."""
    panels = []
    for key, ylab in FIG18_CHANNELS:
        lines_ = {}
        for t in trajs:
            ch = t["channels"]
            if key not in ch or "time_s" not in ch:
                continue
            if key == "lambda" and t.get("strategy") not in LAMBDA_STRATEGIES:
                continue
            y, x = ch[key], ch["time_s"]
            if len(y) != len(x) or all(v is None for v in y):
                continue
            if key == "veh_speed_mps":            # the same cycle for every run: drawn once
                lines_["cycle (all runs)"] = (x, [np.nan if v is None else v for v in y])
                break
            lines_[t["label"]] = (x, [np.nan if v is None else v for v in y])
        if lines_:
            panels.append((ylab, lines_))
    return panels


# ------------------------------------------------------------------------------ 8. Fig. 20
def operating_points_section(data: ReportData) -> Section:
    sec = Section("operating_points", "Engine operating points over the fuel map (Fig. 20)")
    traces = {}
    st0 = None
    comp_steps = _unique_steps(_eval_records(data, "comparison"))
    for st in comp_steps:
        t = {x["label"]: x["channels"] for x in trajectory_records(st.result)
             if not (x.get("disturbance_pct") or 0) > 0
             and "eng_speed_rpm" in x["channels"] and "eng_torque_nm" in x["channels"]}
        if t and st0 is None:
            st0 = st
        traces.update(t)
    if not traces:
        return not_yet(sec, "evaluate", data, "Fig. 20 needs evaluation traces with engine speed and torque.")
    try:
        from phevcal.vehicles import load_vehicle
        veh = load_vehicle("paper_phev")
    except Exception as e:  # noqa: BLE001
        sec.missing = f"The vehicle's engine map could not be loaded ({e})."
        return sec
    pts = {}
    for name, tr in traces.items():
        s = np.asarray([np.nan if x is None else x for x in tr["eng_speed_rpm"]], float)
        q = np.asarray([np.nan if x is None else x for x in tr["eng_torque_nm"]], float)
        on = (s > 100) & (q > 0)
        pts[name] = (s[on], q[on])
    sec.source = provenance(st0, data) + "; map: vehicle paper_phev"
    sec.figures.append(Figure("fig20_operating_points", F.operating_points(
        veh.engine_map, pts, title="Fig. 20: engine operating points over the BSFC map",
        provenance=sec.source, palette=F.colours(list(pts))),
        "Fig. 20: where each strategy runs the engine, over brake-specific fuel consumption contours [g/kWh]."))
    sec.filled = True
    return sec


# ------------------------------------------------------------------------------ 9. Table 6
def disturbance_section(data: ReportData) -> Section:
    sec = Section("disturbance", "State disturbance (Table 6, Fig. 21)")
    recs = [(st, r) for st, r in _eval_records(data, "disturbance")]
    if not recs:
        return not_yet(sec, "evaluate", data, "Table 6 needs evaluation records with 'disturbance_pct'.")
    by = defaultdict(list)
    for _, r in recs:
        by[(r.get("strategy"), float(r.get("disturbance_pct") or 0.0))].append(r)
    cols = [("ice_power_fluctuation_pct", "ICE power fluctuation [%]"), ("final_soc_frac", "final SOC [-]"),
            ("fuel_l", "fuel [L]"), ("fuel_change_pct", "fuel change [%]")]
    rows = [[s, d] + [_pm(*_mean_sd([x.get(k) for x in v])) for k, _ in cols] for (s, d), v in sorted(by.items())]
    sec.html.append(table(["strategy", "disturbance [%]"] + [lab for _, lab in cols], rows))
    prov = provenance(recs[0][0], data)
    sec.source = sec.source or prov
    for key, lab, fig in (("fuel_change_pct", "fuel change [%]", "fig21_fuel_change"),
                          ("ice_power_fluctuation_pct", "ICE power fluctuation [%]", "fig21_fluctuation")):
        series = {}
        for s in sorted({k[0] for k in by}):
            ds = sorted(d for (ss, d) in by if ss == s)
            series[s] = (ds, [_mean_sd([x.get(key) for x in by[(s, d)]])[0] for d in ds])
        sec.figures.append(Figure(fig, F.lines(series, xlabel="state disturbance [%]", ylabel=lab,
                                               title=f"Fig. 21 / Table 6: {lab}", provenance=prov, markers=True),
                                  f"{lab} against the noise level on the agents' state inputs."))
    sec.filled = True
    return sec


# ------------------------------------------------------------------------------ 10. SIL
def sil_section(data: ReportData) -> Section:
    sec = Section("sil", "Software-in-the-loop over CAN")
    runs = data.extra_runs.get("sil") or []
    if not runs:
        sec.missing = "No data yet: no finished 'phevcal sil' run in the tracking store (run 'phevcal sil' to add one)."
        return sec
    rows = []
    for r in runs:
        m = {x["key"]: x["value"] for x in r.get("metrics") or [] if x.get("step") is None}
        rows.append([r["id"], (r.get("params") or {}).get("strategy"), (r.get("params") or {}).get("cycle"),
                     m.get("latency_median_ms"), m.get("latency_p99_ms"), m.get("latency_max_ms"),
                     m.get("deadline_misses"), m.get("fuel_diff_pct")])
    sec.html.append(table(["run", "strategy", "cycle", "latency median [ms]", "latency p99 [ms]", "latency max [ms]",
                           "deadline misses [count]", "fuel vs offline [%]"], rows))
    for r in runs[:4]:                      # latency histograms from the runs' result.json artifacts
        art = next((a for a in r.get("artifacts") or [] if a.get("kind") == "sil"), None)
        try:
            doc = json.loads(Path(art["path"]).read_text()) if art else {}
        except (OSError, ValueError):
            doc = {}
        h = doc.get("latency_hist") or {}
        if h.get("edges_s") and h.get("counts"):
            edges = [1e3 * e for e in h["edges_s"]]
            labels = [f"{a:.2g}-{b:.2g}" for a, b in zip(edges[:-1], edges[1:])]
            sec.source = sec.source or f"sil run {r['id']} ({art['path']})"
            sec.figures.append(Figure(f"sil_latency_run{r['id']}", F.bars(
                labels, {"control steps": h["counts"]}, ylabel="control steps [count]",
                title=f"SIL run {r['id']}: controller latency [ms]", provenance=f"sil run {r['id']}; {art['path']}"),
                f"Latency of every control step of SIL run {r['id']} (bins in ms)."))
    sec.filled = True
    return sec


# ------------------------------------------------------------------------------ traces
def trajectory_records(result: dict | None) -> list[dict]:
    """The per-step trajectories of an evaluate result: [{label, strategy, seed, tau, disturbance_pct,
    channels: {name: [values]}}].

    ``phevcal evaluate --traces`` writes a list of {strategy, seed, ..., channels}; results recorded
    by earlier versions hold a {label: channels} dict (the strategy is the label's first word) or
    file paths. Labels get the seed, and τ when the runs hold more than one τ.
    """
    if not result:
        return []
    out = []
    v = result.get("trajectories")
    if v is None:
        v = result.get("traces")
    if isinstance(v, list):
        for i, tr in enumerate(v):
            if not isinstance(tr, dict):
                continue
            ch = tr.get("channels")
            ch = _load_trace(ch if ch is not None else (tr.get("trace") or tr.get("path") or tr))
            if ch:
                out.append({"strategy": tr.get("strategy") or tr.get("name") or str(i), "seed": tr.get("seed"),
                            "tau": tr.get("tau"), "disturbance_pct": tr.get("disturbance_pct"), "channels": ch})
    elif isinstance(v, dict):
        for name, tr in v.items():
            ch = _load_trace(tr)
            if ch:
                strat = str(name).split(" ")[0]
                seed = None
                if "(seed " in str(name):
                    seed = str(name).split("(seed ", 1)[1].split(")")[0]
                out.append({"strategy": strat, "seed": seed, "tau": None, "disturbance_pct": None,
                            "channels": ch, "label": str(name)})
    elif isinstance(v, str):
        t = _load_trace(v)
        if t and "strategy" in t:
            for s in sorted(set(t["strategy"])):
                idx = [i for i, x in enumerate(t["strategy"]) if x == s]
                out.append({"strategy": str(s), "seed": None, "tau": None, "disturbance_pct": None,
                            "channels": {k: [vals[i] for i in idx] for k, vals in t.items() if k != "strategy"}})
    for r in _records(result, "results"):
        p = r.get("trace_path") or r.get("trajectory_path")
        t = _load_trace(p) if p else None
        if t:
            out.append({"strategy": r.get("strategy"), "seed": r.get("seed"), "tau": r.get("tau"),
                        "disturbance_pct": r.get("disturbance_pct"), "channels": t})
    for it in result.get("fan_out") or []:
        out += trajectory_records(it.get("result"))
    several_tau = len({t["tau"] for t in out if t.get("tau") is not None}) > 1
    for t in out:
        if "label" not in t:
            lab = str(t["strategy"]) + (f" (seed {t['seed']})" if t.get("seed") is not None else "")
            if several_tau and t.get("tau") is not None:
                lab += f" τ={float(t['tau']):g}"
            if (t.get("disturbance_pct") or 0) > 0:
                lab += f" {float(t['disturbance_pct']):g} % noise"
            t["label"] = lab
        ch = t["channels"]
        if "time_s" not in ch and ch:
            n = len(next(iter(ch.values())))
            ch["time_s"] = list(range(n))
    return out


def _load_trace(tr) -> dict[str, list] | None:
    if isinstance(tr, dict):
        arrs = {k: v for k, v in tr.items() if isinstance(v, list) and v and not isinstance(v[0], (dict, list))}
        return arrs or None
    if isinstance(tr, str):
        p = Path(tr)
        if not p.exists():
            return None
        try:
            if p.suffix == ".json":
                return _load_trace(json.loads(p.read_text()))
            import pandas as pd
            df = pd.read_parquet(p) if p.suffix == ".parquet" else pd.read_csv(p)
            return {c: df[c].tolist() for c in df.columns}
        except Exception:  # noqa: BLE001
            return None
    return None


SECTIONS = [dataset_section, features_section, residual_section, diagnosis_section, learning_section,
            tau_section, comparison_section, operating_points_section, disturbance_section, sil_section]


def headline(data: ReportData) -> dict:
    """The demo's headline: Table 5 if there is an evaluation, else Table 2's test rows."""
    recs = [r for st, r in _eval_records(data, "comparison")]
    if recs:
        heads, rows = comparison_rows(recs)
        return {"table": "Table 5 (strategy comparison)", "columns": heads,
                "rows": [[str(c) if isinstance(c, _Raw) else c for c in r] for r in rows]}
    st = data.first_ok("fit-residual")
    if st is not None:
        recs = [r for r in _records(st.result, "comparison") if r.get("split") == "test"]
        heads = ["target", "model", "mode", "MAE", "MSE", "MRE [-]", "unit of MAE"]
        return {"table": "Table 2 (residual models, test split)", "columns": heads,
                "rows": [[r.get("target"), r.get("model"), r.get("mode"), r.get("mae"), r.get("mse"), r.get("mre"),
                          r.get("unit")] for r in recs]}
    st = data.first_ok("ingest")
    if st is not None:
        tests = _records(st.result, "tests")
        return {"table": "dataset summary", "columns": ["test", "distance [km]", "fuel economy [L/100 km]"],
                "rows": [[t.get("id"), t.get("distance_km"), t.get("fuel_l_per_100km")] for t in tests]}
    return {"table": None, "columns": [], "rows": []}
