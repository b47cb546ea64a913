"""Write the report: one self-contained HTML file (figures embedded as base64 PNG, inline CSS,
no external request -- it opens offline) and the same figures as PNG files beside it.

Written to a temporary directory and renamed into place, so an interrupted report never leaves
half a directory; an existing report directory is replaced as a whole.
"""

from __future__ import annotations

import base64
import datetime as _dt
import json
import os
import shutil
import tempfile
from pathlib import Path

from phevcal.report.data import ReportData, collect
from phevcal.report.sections import SECTIONS, Section, esc, headline

CSS = """
body{font-family:-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:0 auto;max-width:1100px;padding:1em 2em;color:#222}
h1{font-size:1.6em;margin-bottom:.2em} h2{border-bottom:2px solid #2a6;padding-bottom:.2em;margin-top:2em}
h3{margin-bottom:.3em} table{border-collapse:collapse;margin:.6em 0;font-size:.85em}
th,td{border:1px solid #ccc;padding:3px 7px;text-align:right} th{background:#eef5f0}
td:first-child,th:first-child{text-align:left} figure{margin:1em 0} figure img{max-width:100%;border:1px solid #ddd}
figcaption{font-size:.8em;color:#444} .missing{background:#fff6e0;border-left:4px solid #e0a000;padding:.5em 1em}
.meta{color:#555;font-size:.85em} .note{color:#666;font-size:.85em} nav a{margin-right:.8em;font-size:.9em}
.filled{color:#2a6} .empty{color:#b70}
"""

# After load, every figure reports whether it decoded with a size (checked by the browser test).
CHECK_JS = """
window.addEventListener('load', function () {
  var imgs = document.querySelectorAll('img[data-figure]'), ok = 0;
  imgs.forEach(function (im) {
    var good = im.complete && im.naturalWidth > 0 && im.naturalHeight > 0;
    im.setAttribute('data-rendered', good ? 'yes' : 'no');
    im.setAttribute('data-natural-width', String(im.naturalWidth));
    if (good) ok++;
  });
  var c = document.getElementById('render-check');
  c.setAttribute('data-total', String(imgs.length)); c.setAttribute('data-ok', String(ok));
});
"""


def _html(data: ReportData, sections: list[Section], title: str, generated: str) -> str:
    nav = " ".join(f'<a href="#{s.id}" class="{"filled" if s.filled else "empty"}">{esc(s.title.split(" (")[0])}</a>'
                   for s in sections)
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{esc(title)}</title>"
             f"<style>{CSS}</style></head><body>",
             f"<h1>{esc(title)}</h1>",
             f"<p class='meta'>Pipeline <b>{esc(data.pipeline)}</b>, run {esc(data.pipeline_run)}; "
             f"tracking store <code>{esc(data.store_path)}</code>; generated {esc(generated)}. "
             f"{sum(s.filled for s in sections)} of {len(sections)} sections have data.</p>",
             f"<nav>{nav}</nav>"]
    from phevcal.report.sections import STEP_STATUS, table
    if data.run_status and data.run_status != "finished":
        what = {"running": "is still running", "killed": "did not finish: its process was killed (nothing "
                "recorded its end)", "interrupted": "was interrupted", "failed": "stopped at a failing stage"}
        parts.append(f"<p class='missing' id='run-status' data-status='{esc(data.run_status)}'>This pipeline run "
                     f"{esc(what.get(data.run_status, data.run_status))}"
                     f"{(': ' + esc(data.run_error)) if data.run_error else ''}. The stages that finished are "
                     "shown; the others are marked below. Run the same pipeline again to resume.</p>")
    steps = [[s.name, s.stage, s.status or "–", STEP_STATUS.get(s.status or "", ""),
              s.run_id or "–", "yes" if s.ok else "no"] for s in data.steps]
    parts.append("<h2 id='steps'>Pipeline stages</h2>" + table(
        ["step", "stage", "status", "meaning", "run holding its outputs", "result in this report"], steps))
    for sec in sections:
        parts.append(f"<section id='{sec.id}' data-filled='{'yes' if sec.filled else 'no'}'><h2>{esc(sec.title)}</h2>")
        if not sec.filled:
            parts.append(f"<p class='missing'>{esc(sec.missing or 'No data yet.')}</p>")
        parts.extend(sec.html)
        for fig in sec.figures:
            b64 = base64.b64encode(fig.png).decode()
            parts.append(f"<figure><img data-figure='{esc(fig.name)}' alt='{esc(fig.caption)}' "
                         f"src='data:image/png;base64,{b64}'><figcaption>{esc(fig.caption)} "
                         f"<br><span class='src'>Source: {esc(sec.source or 'see the run lineage')}</span> "
                         f"(PNG: figures/{esc(fig.name)}.png)</figcaption></figure>")
        parts.append("</section>")
    parts.append(f"<div id='render-check' data-total='?' data-ok='?'></div><script>{CHECK_JS}</script>")
    parts.append("</body></html>")
    return "\n".join(parts)


def build_report(store, *, pipeline_run: int | None = None, pipeline_name: str | None = None,
                 out_dir=None, title: str | None = None, steps: dict | None = None) -> dict:
    """Build the report of a pipeline run; returns {html, figures, sections, sections_filled, headline}."""
    from phevcal.paths import artifacts_root
    data = collect(store, pipeline_run=pipeline_run, pipeline_name=pipeline_name, steps=steps)
    out = Path(out_dir) if out_dir else artifacts_root() / "reports" / (data.pipeline or "report")
    sections = []
    for fn in SECTIONS:
        try:
            sections.append(fn(data))
        except Exception as e:  # noqa: BLE001 -- one bad section must not hide the others
            s = Section(fn.__name__.replace("_section", ""), fn.__name__.replace("_section", "").title())
            s.missing = f"This section could not be built from the recorded data: {type(e).__name__}: {e}"
            sections.append(s)
    generated = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")
    title = title or f"phevcal report — pipeline {data.pipeline}"
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        (tmp / "figures").mkdir()
        names = []
        for sec in sections:
            for fig in sec.figures:
                (tmp / "figures" / f"{fig.name}.png").write_bytes(fig.png)
                names.append(fig.name)
        (tmp / "report.html").write_text(_html(data, sections, title, generated), encoding="utf-8")
        head = headline(data)
        meta = {"pipeline": data.pipeline, "pipeline_run": data.pipeline_run, "generated": generated,
                "run_status": data.run_status,
                "steps": [{"name": s.name, "stage": s.stage, "status": s.status, "run_id": s.run_id,
                           "in_report": s.ok} for s in data.steps],
                "sections": [{"id": s.id, "title": s.title, "filled": s.filled, "missing": s.missing,
                              "figures": [f.name for f in s.figures]} for s in sections], "headline": head}
        (tmp / "report.json").write_text(json.dumps(meta, indent=1, default=str))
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
            "figures": [str(out / "figures" / f"{n}.png") for n in names],
            "sections": meta["sections"], "sections_filled": sum(s.filled for s in sections),
            "headline": head, "pipeline": data.pipeline, "pipeline_run": data.pipeline_run,
            "run_status": data.run_status, "steps": meta["steps"]}
