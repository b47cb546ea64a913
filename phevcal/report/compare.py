"""The compare view as a report: two runs (or two plant versions) with their metrics side by side,
each with its unit, in one self-contained HTML file (opens offline) plus the figure as PNG.

The rows come from ``phevcal.pipeline.gc.compare_runs`` (the same numbers as ``phevcal gc
--compare``); the unit of a metric is the one its name carries (``*_l_per_100km``, ``mae [g/s]``,
``*_frac``, ...), see ``unit_of``.
"""

from __future__ import annotations

import base64
import datetime as _dt
import json
import os
import re
import shutil
import tempfile
from pathlib import Path

from phevcal.report import figures as F
from phevcal.report.sections import esc, table

# name suffix -> unit, longest first (units live in names: docs/CONTRACTS.md)
_SUFFIX_UNITS = [("_l_per_100km", "L/100 km"), ("_kwh_per_100km", "kWh/100 km"), ("_frac", "-"), ("_pct", "%"),
                 ("_kwh", "kWh"), ("_kw", "kW"), ("_gps", "g/s"), ("_rpm", "rpm"), ("_nm", "N·m"), ("_ms", "ms"),
                 ("_s", "s"), ("_km", "km"), ("_kg", "kg"), ("_g", "g"), ("_l", "L"), ("_c", "°C"),
                 ("_steps", "count"), ("_starts", "count"), ("starts", "count"), ("_count", "count"),
                 ("misses", "count"), ("episodes", "count"), ("_filled", "count"), ("effects_added", "count"),
                 ("return", "- (episode return)"), ("mre", "-"), ("ratio_to_dp", "-")]


def unit_of(metric: str) -> str:
    """The unit a metric's name carries; '' when it carries none."""
    m = re.search(r"\s\[([^\]]+)\]$", metric)            # 'coolant/lstm/free_run mae [degC]'
    if m:
        return m.group(1)
    base = re.sub(r"\[[^\]]*\]$", "", metric)             # 'final_return[seed=0]' -> 'final_return'
    last = re.split(r"[\s./]", base)[-1].lower()
    for target, unit in (("coolant", "°C"), ("fuel", "g/s")):   # residual errors: mae / mse of a target
        if target in base.lower() and last in ("mae", "rmse"):
            return unit
        if target in base.lower() and last == "mse":
            return f"({unit})²"
    for suf, unit in _SUFFIX_UNITS:
        if last.endswith(suf):
            return unit
    return ""


def _identity(x: dict) -> str:
    parts = [f"{x.get('stage')} {x.get('id')}"]
    for k in ("pipeline", "status", "path"):
        if x.get(k):
            parts.append(f"{k} {x[k]}")
    return ", ".join(parts)


def build_compare_report(cmp: dict, out_dir, *, title: str | None = None) -> dict:
    """Write the compare report of ``compare_runs``' result ``cmp``; returns {html, figures, rows}."""
    rows = []
    for m in cmp["metrics"]:
        rows.append({**m, "unit": m.get("unit") or unit_of(m["metric"])})
    a, b = cmp["a"], cmp["b"]
    title = title or f"phevcal compare — {a.get('stage')} {a.get('id')} vs {b.get('stage')} {b.get('id')}"
    both = [r for r in rows if r["a"] is not None and r["b"] is not None]
    changed = sorted((r for r in both if r["diff_pct"] is not None and r["diff"] != 0),
                     key=lambda r: -abs(r["diff_pct"]))[:30]
    figs = []
    if changed:
        labels = [f"{r['metric'][-60:]} [{r['unit'] or '?'}]" for r in changed]
        figs.append(("compare_changes", F.hbars(labels, {"B vs A [%]": [r["diff_pct"] for r in changed]},
                                                xlabel="change B vs A [%] (relative to A)",
                                                title=f"The {len(changed)} metrics that changed most",
                                                provenance=f"A: {_identity(a)}; B: {_identity(b)}"),
                     "Relative change of every metric that both runs recorded, largest first."))
    generated = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")
    body = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{esc(title)}</title>",
            "<style>body{font-family:Helvetica,Arial,sans-serif;max-width:1100px;margin:0 auto;padding:1em 2em}"
            "table{border-collapse:collapse;font-size:.85em}th,td{border:1px solid #ccc;padding:3px 7px;"
            "text-align:right}th{background:#eef5f0}td:first-child,th:first-child{text-align:left}"
            "td:nth-child(2){text-align:left}figure img{max-width:100%}.meta{color:#555;font-size:.85em}</style>"
            "</head><body>",
            f"<h1>{esc(title)}</h1>",
            f"<p class='meta'>A: <b>{esc(_identity(a))}</b><br>B: <b>{esc(_identity(b))}</b><br>generated "
            f"{esc(generated)}; {len(rows)} metrics, {len(both)} recorded by both, {len(changed)} changed.</p>"]
    order = sorted(rows, key=lambda r: r["metric"])
    body.append("<section id='metrics'><h2>Metrics side by side</h2>" + table(
        ["metric", "unit", "A", "B", "B − A", "B − A [%]"],
        [[r["metric"], r["unit"] or "–", r["a"], r["b"], r["diff"], r["diff_pct"]] for r in order]) + "</section>")
    for name, png, cap in figs:
        body.append(f"<figure><img data-figure='{esc(name)}' alt='{esc(cap)}' src='data:image/png;base64,"
                    f"{base64.b64encode(png).decode()}'><figcaption>{esc(cap)} (PNG: figures/{name}.png)"
                    "</figcaption></figure>")
    from phevcal.report.build import CHECK_JS
    body.append(f"<div id='render-check' data-total='?' data-ok='?'></div><script>{CHECK_JS}</script></body></html>")
    out = Path(out_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        (tmp / "figures").mkdir()
        for name, png, _ in figs:
            (tmp / "figures" / f"{name}.png").write_bytes(png)
        (tmp / "report.html").write_text("\n".join(body), encoding="utf-8")
        (tmp / "compare.json").write_text(json.dumps({"a": a, "b": b, "metrics": rows}, indent=1, default=str))
        old = None
        if out.exists():
            old = out.with_name(f".{out.name}.old-{os.getpid()}")
            os.rename(out, old)
        os.rename(tmp, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {"html": str(out / "report.html"), "dir": str(out),
            "figures": [str(out / "figures" / f"{n}.png") for n, _, _ in figs], "a": a, "b": b, "metrics": rows}


