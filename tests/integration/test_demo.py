"""`phevcal demo` end to end on a small pipeline of python steps (the real demo, on raw_data/, takes
minutes and is run by hand / by the README's first command): it runs the pipeline, builds the
report and ends with where the report is and the headline table; a second run reuses everything."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

from typer.testing import CliRunner

from phevcal.cli.main import app

PIPE = """
[pipeline]
name = "tinydemo"

[[stage]]
name = "ingest"
uses = "ingest"
[stage.params]
inputs = ["{logs}/d3_*.txt"]
name = "tiny"

[[stage]]
name = "report"
uses = "report"
after = ["ingest"]
"""


def test_demo_prints_report_and_headline_then_reuses(tmp_path, monkeypatch):
    root = Path(__file__).resolve().parents[2]
    monkeypatch.setenv("PHEVCAL_HOME", str(tmp_path / "art"))
    monkeypatch.delenv("PHEVCAL_DB", raising=False)
    monkeypatch.chdir(tmp_path)
    p = tmp_path / "tiny.toml"
    p.write_text(textwrap.dedent(PIPE.format(logs=root / "tests" / "data" / "measured")))
    r = CliRunner().invoke(app, ["demo", "--pipeline", str(p)])
    assert r.exit_code == 0, r.output
    out = r.stdout
    assert "report: " in out and "report.html" in out
    html = Path(out.split("report: ")[1].split()[0])
    assert html.exists() and "Dataset summary" in html.read_text()
    # the headline: the dataset table (no evaluation in this pipeline), Camry UDDS 6.09 L/100 km
    assert "dataset summary:" in out and "d3_2018_camry_udds_61811012" in out
    assert "6.08" in out or "6.09" in out
    r = CliRunner().invoke(app, ["demo", "--pipeline", str(p), "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["nothing_to_do"] and doc["report"]["html"] == str(html)
