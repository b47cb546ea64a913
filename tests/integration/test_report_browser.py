"""Open the report in a real browser (headless Chromium from Debian's packages): every figure
must decode with a size, the page must render with content, and a screenshot is taken."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from phevcal.report.build import build_report
from phevcal.report.example import make_example_store

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-extensions", "--disable-default-apps"]

pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed "
                                "(apt-get install -y chromium); the browser test needs it")


def _chromium(args, tmp_path, timeout=90):
    prof = tmp_path / "profile"
    prof.mkdir(exist_ok=True)
    return subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={prof}", *args], capture_output=True,
                          text=True, timeout=timeout)


def test_report_renders_every_figure_in_chromium(tmp_path):
    st, prid = make_example_store(tmp_path / "store")
    info = build_report(st, pipeline_run=prid, out_dir=tmp_path / "report")
    url = (tmp_path / "report" / "report.html").resolve().as_uri()
    dom = _chromium(["--dump-dom", "--virtual-time-budget=5000", url], tmp_path).stdout
    m = re.search(r'id="render-check"[^>]*', dom)
    assert m, dom[-2000:]
    total = int(re.search(r'data-total="(\d+)"', m.group(0)).group(1))
    ok = int(re.search(r'data-ok="(\d+)"', m.group(0)).group(1))
    assert total == len(info["figures"]) and total >= 12
    assert ok == total, f"{total - ok} figures did not render"
    widths = [int(w) for w in re.findall(r'data-natural-width="(\d+)"', dom)]
    assert len(widths) == total and min(widths) > 100
    assert dom.count('data-rendered="yes"') == total

    shot = tmp_path / "report.png"
    _chromium([f"--screenshot={shot}", "--window-size=1200,4000", "--hide-scrollbars", url], tmp_path)
    assert shot.exists()
    import matplotlib.image as mpimg
    img = np.asarray(mpimg.imread(str(shot)))[..., :3]
    assert img.shape[0] >= 3000 and img.std() > 0.05        # a page with content, not a blank one
    shutil.copy(shot, tmp_path / "report" / "screenshot.png")


def test_compare_report_renders_in_chromium(tmp_path):
    from phevcal.report.compare import build_compare_report
    cmp = {"a": {"stage": "pipeline", "id": 3, "pipeline": "demo"}, "b": {"stage": "pipeline", "id": 9, "pipeline": "demo"},
           "metrics": [{"metric": f"evaluate.{s}/wltc corrected_fuel_l_per_100km", "a": 6.0 + i, "b": 5.8 + i,
                        "diff": -0.2, "diff_pct": -20 / (6.0 + i)} for i, s in enumerate(("dp", "a-ecms", "rb"))]}
    info = build_compare_report(cmp, tmp_path / "cmp")
    dom = _chromium(["--dump-dom", "--virtual-time-budget=5000", Path(info["html"]).resolve().as_uri()],
                    tmp_path).stdout
    m = re.search(r'id="render-check"[^>]*', dom)
    assert m, dom[-2000:]
    assert re.search(r'data-total="1"', m.group(0)) and re.search(r'data-ok="1"', m.group(0))
    assert "L/100 km" in dom and "-3.333" in dom
