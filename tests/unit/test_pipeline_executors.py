"""Executors: the same seeded work gives the same results serially, on a process pool and on Ray
(a private local Ray bound to 127.0.0.1, started by the test), and Ray really runs it in workers."""

from __future__ import annotations

import os

import pytest

from phevcal.pipeline.executors import LocalExecutor, SerialExecutor, get_executor
from phevcal.pipeline.selftest import fit_seeded
from phevcal.errors import PhevcalError


def _task(seed):
    return fit_seeded({"seed": seed, "n": 200}, {})["result"]



def test_serial_and_pool_agree_and_keep_item_order():
    serial = SerialExecutor().map(_task, [3, 1, 2])
    pool = LocalExecutor(workers=2)
    try:
        par = pool.map(_task, [3, 1, 2])
    finally:
        pool.shutdown()
    assert [r["seed"] for r in par] == [3, 1, 2]
    assert [r["coef"] for r in par] == [r["coef"] for r in serial]
    assert len({tuple(r["coef"]) for r in serial}) == 3             # different seeds, different fits
    assert {r["where"]["pid"] for r in par} - {os.getpid()}           # the pool ran them elsewhere


def test_unknown_executor_is_a_clear_error():
    with pytest.raises(PhevcalError, match="unknown executor"):
        get_executor("spark")


RAY_CHILD = r"""
import json, os, sys
from phevcal.pipeline.executors import RayExecutor
from phevcal.pipeline.stages import run_stage_task
import ray
ex = RayExecutor(address=None, num_cpus=2)
payloads = [{"uses": "python", "where": "", "upstream": {},
             "params": {"function": "phevcal.pipeline.selftest:fit_seeded", "seed": s, "n": 200}}
            for s in (0, 1, 2)]
try:
    out = ex.map(run_stage_task, payloads)
    nodes = [n["NodeManagerAddress"] for n in ray.nodes()]
finally:
    ex.shutdown()

def listening():
    addrs = set()
    for f in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in open(f).read().splitlines()[1:]:
            parts = line.split()
            if parts[3] == "0A":
                addrs.add(parts[1].split(":")[0])
    return sorted(addrs)

ifaces = sorted(ln.split(":")[0].strip() for ln in open("/proc/net/dev").read().splitlines()[2:])
print("RESULT" + json.dumps({"results": [o["result"] for o in out], "nodes": nodes, "ifaces": ifaces,
                             "driver_pid": os.getpid(), "still_up": ray.is_initialized()}))
"""


def test_ray_gives_the_same_results_in_ray_workers(tmp_path):
    """A private Ray in a network namespace that has only the loopback interface: nothing it
    starts can reach or be reached from any other address."""
    import json
    import shutil
    import subprocess
    import sys
    import tempfile
    pytest.importorskip("ray", reason="Ray is optional (pip install 'phevcal[ray]')")
    if not shutil.which("unshare") or subprocess.run(["unshare", "-n", "true"], capture_output=True).returncode:
        pytest.skip("cannot start a loopback-only network namespace (unshare -n) to confine Ray")
    short = tempfile.mkdtemp(prefix="ray", dir="/tmp")      # AF_UNIX socket paths must stay short
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", RAY_TMPDIR=short, PYTHONPATH=os.pathsep.join(sys.path))
    script = tmp_path / "ray_child.py"
    script.write_text(RAY_CHILD)
    try:
        p = subprocess.run(["unshare", "-n", "sh", "-c", f"ip link set lo up && exec {sys.executable} {script}"],
                           capture_output=True, text=True, timeout=240, env=env)
    finally:
        shutil.rmtree(short, ignore_errors=True)
    line = next((ln for ln in p.stdout.splitlines() if ln.startswith("RESULT")), None)
    assert line, p.stdout[-3000:] + p.stderr[-3000:]
    doc = json.loads(line[6:])
    assert doc["ifaces"] == ["lo"] and set(doc["nodes"]) == {"127.0.0.1"}
    assert not doc["still_up"]
    got = doc["results"]
    want = SerialExecutor().map(_task, [0, 1, 2])
    assert [r["coef"] for r in got] == [r["coef"] for r in want]          # same seeds, same fits
    assert [r["test_mae"] for r in got] == [r["test_mae"] for r in want]
    assert all(r["where"]["ray_worker"] for r in got)                     # ran inside Ray workers
    assert all(r["where"]["pid"] != doc["driver_pid"] for r in got)


def test_a_failing_task_stops_the_other_workers_at_once():
    import time
    from phevcal.pipeline.selftest import fail_fast_or_sleep
    ex = LocalExecutor(workers=2)
    t0 = time.monotonic()
    with pytest.raises(ValueError, match="item 0 fails"):
        ex.map(fail_fast_or_sleep, [0, 1])
    ex.shutdown()
    assert time.monotonic() - t0 < 45          # the sleeping worker was terminated, not waited for
