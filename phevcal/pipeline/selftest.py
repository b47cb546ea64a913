"""Small functions for ``uses = "python"`` steps: examples of a user step, and what the tests of
the runner and the executors drive (they are importable in a pool process or a Ray worker,
which a function defined in a test file is not always).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from phevcal.hashing import sha256_file
from phevcal.paths import artifacts_root


def write_value(params: dict, inputs: dict) -> dict:
    """Write ``{"value": params.value + sum of upstream values}`` as an artifact file.

    The file lives under ``$PHEVCAL_HOME/selftest/<tag>.json``; counts its calls in
    ``$PHEVCAL_HOME/selftest/calls.log`` so a test can see what really ran.
    """
    root = artifacts_root() / "selftest"
    root.mkdir(parents=True, exist_ok=True)
    up = 0.0
    for a in inputs.values():
        if a.path and Path(a.path).exists():
            up += json.loads(Path(a.path).read_text())["value"]
    value = float(params.get("value", 0)) + up
    tag = str(params.get("tag", "x"))
    path = root / f"{tag}.json"
    path.write_text(json.dumps({"value": value}))
    with open(root / "calls.log", "a") as f:
        f.write(tag + "\n")
    kind = str(params.get("kind", "thing"))
    return {"result": {"value": value, "tag": tag},
            "outputs": {kind: {"ref": str(path), "path": str(path), "sha256": sha256_file(path)}},
            "metrics": {"value": value}}


def fail(params: dict, inputs: dict) -> dict:
    from phevcal.errors import PhevcalError
    raise PhevcalError(str(params.get("message", "this step fails on purpose")), fix="none: it is a test")


def interrupt(params: dict, inputs: dict) -> dict:
    raise KeyboardInterrupt


def fit_seeded(params: dict, inputs: dict) -> dict:
    """A small seeded model fit: ridge regression (numpy) on noisy data drawn from ``seed``.

    Returns the fitted coefficients and the held-out MAE, plus where it ran (pid, Ray worker id).
    The same seed gives the same numbers on any executor.
    """
    import numpy as np

    from phevcal.pipeline.executors import task_info
    seed = int(params.get("seed", 0))
    n = int(params.get("n", 400))
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 3))
    y = X @ np.array([1.5, -2.0, 0.5]) + rng.normal(scale=0.1, size=n)
    alpha = float(params.get("alpha", 1.0))
    Xt, yt = X[: n // 2], y[: n // 2]
    coef = np.linalg.solve(Xt.T @ Xt + alpha * np.eye(3), Xt.T @ yt)      # ridge, closed form
    mae = float(np.mean(np.abs(X[n // 2:] @ coef - y[n // 2:])))
    return {"result": {"seed": seed, "coef": [float(c) for c in coef], "test_mae": mae,
                       "where": task_info(), "driver_pid": int(os.environ.get("PHEVCAL_DRIVER_PID", "0"))},
            "metrics": {"test_mae": mae}}


def sleep(params: dict, inputs: dict) -> dict:
    """Touch ``$PHEVCAL_HOME/selftest/sleeping`` then sleep ``seconds`` (for the Ctrl-C test)."""
    import time
    root = artifacts_root() / "selftest"
    root.mkdir(parents=True, exist_ok=True)
    (root / "sleeping").write_text(str(os.getpid()))
    (root / f"sleeping-{os.getpid()}").write_text(str(os.getpid()))     # one per process (fan-out tests)
    time.sleep(float(params.get("seconds", 30)))
    return {"result": {"slept_s": float(params.get("seconds", 30))}}


def fail_fast_or_sleep(x: int) -> int:
    """Task for the executor test: item 0 fails at once, the others would sleep 60 s."""
    import time
    if x == 0:
        time.sleep(0.5)
        raise ValueError("item 0 fails")
    time.sleep(60)
    return x
