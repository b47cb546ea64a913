"""Where the wide work runs: a local process pool (default) or a Ray cluster.

The runner fans a stage out over the items of its ``fan_out`` table (seeds, tau values, model
families, targets, files...): one task per item. Every task is an independent call with its own
parameters (its own seed), so the results do not depend on the executor, on the number of workers
or on the order tasks finish in -- ``map`` returns results in item order.

Workers return results; only the driver writes the tracking store (sqlite is one machine's file).
A task that runs a stage's command gets a scratch store of its own (``PHEVCAL_DB`` pointed at a
temporary file that is thrown away) so that nothing but the driver touches the real one.
Artifacts a task writes go under ``PHEVCAL_HOME``, which on a cluster must be a shared file
system (see docs/scale_out.md).

Ray is optional (``pip install phevcal[ray]``): ``RayExecutor(address=None)`` starts a local
Ray bound to 127.0.0.1 (usage statistics off, no dashboard); ``address="ray://head:10001"`` or
``"auto"`` joins a running cluster.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from typing import Callable, Iterable

from phevcal.errors import PhevcalError


def task_info() -> dict:
    """Where the calling code runs (for tests and logs): pid, and the Ray worker id if any."""
    info = {"pid": os.getpid(), "ray_worker": None}
    try:
        import ray  # noqa: F401
        if ray.is_initialized():
            ctx = ray.get_runtime_context()
            wid = ctx.get_worker_id()
            mode = getattr(getattr(ray, "_private", None), "worker", None)
            is_worker = mode is not None and mode.global_worker.mode == mode.WORKER_MODE
            info["ray_worker"] = wid if is_worker else None
    except ImportError:
        pass
    return info


class Executor:
    name = "base"

    def map(self, fn: Callable, items: Iterable, progress: Callable | None = None) -> list:
        """Results in item order; ``progress(done, total)`` after each task finishes."""
        raise NotImplementedError

    def shutdown(self) -> None:
        pass

    def describe(self) -> dict:
        return {"executor": self.name}


class SerialExecutor(Executor):
    """In the driver process, one item after another (``--workers 1``)."""

    name = "serial"

    def map(self, fn, items, progress=None):
        items = list(items)
        out = []
        for x in items:
            out.append(fn(x))
            if progress:
                progress(len(out), len(items))
        return out


class LocalExecutor(Executor):
    """A local process pool; one item alone runs in the driver (no pool start-up cost)."""

    name = "local"

    def __init__(self, workers: int | None = None):
        self.workers = max(1, int(workers or os.cpu_count() or 1))
        self._pool = None

    def map(self, fn, items, progress=None):
        from concurrent.futures import as_completed
        items = list(items)
        if len(items) <= 1 or self.workers == 1:
            return SerialExecutor().map(fn, items, progress)
        if self._pool is None:
            import multiprocessing as mp
            self._pool = ProcessPoolExecutor(max_workers=min(self.workers, len(items)),
                                             mp_context=mp.get_context("spawn"),
                                             initializer=_worker_init)
        futs = {self._pool.submit(fn, x): i for i, x in enumerate(items)}
        out = [None] * len(items)
        try:
            for n, f in enumerate(as_completed(futs), 1):
                out[futs[f]] = f.result()
                if progress:
                    progress(n, len(items))
        except BaseException:
            for f in futs:
                f.cancel()
            self._terminate()          # Ctrl-C / a failed task: stop the other workers now
            raise
        return out

    def _terminate(self):
        if self._pool is None:
            return
        procs = list(getattr(self._pool, "_processes", {}).values())
        for p in procs:
            try:
                p.terminate()
            except Exception:  # noqa: BLE001
                pass
        self._pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            p.join(timeout=10)
        self._pool = None

    def shutdown(self):
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def describe(self):
        return {"executor": self.name, "workers": self.workers}


def _worker_init():
    # one thread per worker process: the pool is the parallelism
    # (torch, numpy's BLAS and xgboost read these when they are first imported in the worker)
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    # Ctrl-C in a terminal reaches the whole process group: the driver decides (it records the
    # interruption and terminates the workers), the workers do not each print a traceback
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class RayExecutor(Executor):
    """Tasks on Ray. ``address=None`` starts a private local Ray on 127.0.0.1."""

    name = "ray"

    def __init__(self, address: str | None = None, num_cpus: int | None = None):
        try:
            import ray
        except ImportError:
            raise PhevcalError("--executor ray needs Ray installed",
                               fix="pip install 'phevcal[ray]' (or pip install 'ray[default]')") from None
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")    # never phone home
        self._ray = ray
        self.address = address
        self.num_cpus = num_cpus
        self._started_here = False
        self._remote = {}

    def _ensure(self):
        ray, address, num_cpus = self._ray, self.address, self.num_cpus
        if not ray.is_initialized():
            env = {"env_vars": {k: os.environ[k] for k in ("PHEVCAL_HOME", "OMP_NUM_THREADS")
                                if k in os.environ}}
            if "PHEVCAL_HOME" in env["env_vars"]:
                env["env_vars"]["PHEVCAL_HOME"] = os.path.abspath(env["env_vars"]["PHEVCAL_HOME"])
            if address:
                ray.init(address=address, runtime_env=env, log_to_driver=False)
            else:
                ray.init(num_cpus=num_cpus or os.cpu_count() or 1, include_dashboard=False,
                         _node_ip_address="127.0.0.1", runtime_env=env, log_to_driver=False,
                         configure_logging=False)
            self._started_here = True

    def map(self, fn, items, progress=None):
        ray = self._ray
        self._ensure()
        rf = self._remote.get(fn)
        if rf is None:
            rf = self._remote[fn] = ray.remote(num_cpus=1)(fn)
        refs = [rf.remote(x) for x in items]
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                if progress:
                    progress(len(refs) - len(pending), len(refs))
        except BaseException:
            for r in pending:
                ray.cancel(r, force=True)
            raise
        return ray.get(refs)

    def shutdown(self):
        if self._started_here and self._ray.is_initialized():
            self._ray.shutdown()

    def describe(self):
        return {"executor": self.name, "address": self.address or "local (127.0.0.1)"}


def get_executor(name: str = "local", *, address: str | None = None, workers: int | None = None) -> Executor:
    name = (name or "local").lower()
    if name == "local":
        return SerialExecutor() if workers == 1 else LocalExecutor(workers)
    if name == "serial":
        return SerialExecutor()
    if name == "ray":
        return RayExecutor(address=address, num_cpus=workers)
    raise PhevcalError(f"unknown executor '{name}'", channel="--executor", fix="use local or ray")
