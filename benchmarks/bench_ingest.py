"""Benchmark: `phevcal ingest` throughput against the raw read-and-write of the same files.

    python benchmarks/bench_ingest.py                 # the real run: >= 500 MB of CSV and of MDF4
    python benchmarks/bench_ingest.py --size-mb 20    # a quick check
    python benchmarks/bench_ingest.py --json          # results as one JSON document on stdout

The dataset is made by repeating sample logs, time running on: the synth sample logs in
``raw_data/*.parquet`` when there are any, else the vendored canonical fixture
``tests/data/ingest/canonical_udds_10hz.parquet``. ``--files`` files of about size/files MB each
are written once as CSV (canonical names) and once as MDF4 (one channel group, canonical names
and units). Then, in the same run and each in its own fresh process (so that its peak resident
memory can be stated):

- ``csv_raw``: ``pyarrow.csv.read_csv`` + ``pyarrow.parquet.write_table`` (zstd) of every file
- ``csv_ingest``: ``phevcal.ingest.ingest`` of the same files (hashing, mapping, validation,
  resampling, cycle recognition, zstd Parquet, manifest)
- ``mdf_raw``: ``asammdf.MDF`` + reading every channel + ``pyarrow.parquet.write_table``
- ``mdf_ingest``: ``phevcal.ingest.ingest`` of the MDF4 files

Reported: MB/s and rows/s of each, the ratio ingest / raw (goal: <= 2), and peak RSS (MB).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _base_logs():
    import pyarrow.parquet as pq

    srcs = sorted((REPO / "raw_data").glob("*.parquet")) or [REPO / "tests/data/ingest/canonical_udds_10hz.parquet"]
    tables = []
    from phevcal.schema import CHANNELS

    for s in srcs:
        t = pq.read_table(s)
        keep = [n for n in t.column_names if n in CHANNELS]
        tables.append(t.select(keep).to_pandas())
    return srcs, tables


def make_files(out: Path, size_mb: float, n_files: int, fmt: str) -> list[Path]:
    import numpy as np
    import pandas as pd
    import pyarrow as pa
    import pyarrow.csv as pacsv

    srcs, bases = _base_logs()
    cols = sorted(set.intersection(*(set(b.columns) for b in bases)), key=list(bases[0].columns).index)
    base = pd.concat([b[cols] for b in bases], ignore_index=True)
    dt = float(np.median(np.diff(bases[0]["time_s"].to_numpy())))
    base["time_s"] = np.arange(len(base)) * dt
    out.mkdir(parents=True, exist_ok=True)
    ext = "csv" if fmt == "csv" else "mf4"

    def tiled(n_rows):
        reps = max(1, int(np.ceil(n_rows / len(base))))
        big = pd.concat([base] * reps, ignore_index=True).iloc[:n_rows].copy()
        big["time_s"] = np.round(np.arange(len(big)) * dt, 6)
        return big

    def write(big, p):
        if fmt == "csv":
            pacsv.write_csv(pa.Table.from_pandas(big, preserve_index=False), p)
        else:
            from asammdf import MDF, Signal
            from phevcal.schema import CHANNELS

            t = big["time_s"].to_numpy()
            m = MDF(version="4.10")
            m.append([Signal(big[c].to_numpy(), t, name=c, unit=CHANNELS[c].unit) for c in cols if c != "time_s"])
            m.save(str(p), overwrite=True)
            m.close()

    # bytes per row of this format, from a sample file, so that the total is at least size_mb
    probe = out / f"probe.{ext}"
    write(tiled(50_000), probe)
    bytes_per_row = probe.stat().st_size / 50_000
    probe.unlink()
    rows_per_file = int(np.ceil(size_mb * 1e6 / n_files / bytes_per_row * 1.01))
    paths = []
    for i in range(n_files):
        p = out / f"log_{i:03d}.{ext}"
        write(tiled(rows_per_file), p)
        paths.append(p)
    return paths


# ---------------------------------------------------------------------------- the measured work
def _child(mode: str, files: list[str], out: str) -> dict:
    # imports first: the timing covers the work, not the interpreter warming up
    import asammdf  # noqa: F401
    import numpy  # noqa: F401
    import pyarrow.csv  # noqa: F401
    import pyarrow.parquet  # noqa: F401

    if mode.endswith("_ingest"):
        os.environ["PHEVCAL_HOME"] = out
        import phevcal.ingest  # noqa: F401
        from phevcal.ingest.recognise import _cycle_speed, CANDIDATES
        for c in CANDIDATES:  # built-in cycle traces are loaded once per process
            _cycle_speed(c)
    t0 = time.perf_counter()
    rows = 0
    if mode == "csv_raw":
        import pyarrow.csv as pacsv
        import pyarrow.parquet as pq

        for i, f in enumerate(files):
            tbl = pacsv.read_csv(f)
            rows += tbl.num_rows
            pq.write_table(tbl, Path(out) / f"{i}.parquet", compression="zstd")
            del tbl
    elif mode == "mdf_raw":
        import numpy as np
        import pyarrow as pa
        import pyarrow.parquet as pq
        from asammdf import MDF

        for i, f in enumerate(files):
            m = MDF(f)
            cols = {}
            for gi, grp in enumerate(m.groups):
                master = m.masters_db.get(gi)
                for ci, ch in enumerate(grp.channels):
                    sig = m.get(group=gi, index=ci)
                    if ci == master:
                        continue
                    cols.setdefault("time", np.asarray(sig.timestamps))
                    cols[ch.name] = np.asarray(sig.samples)
            m.close()
            rows += len(cols["time"])
            pq.write_table(pa.table(cols), Path(out) / f"{i}.parquet", compression="zstd")
            del cols
    elif mode in ("csv_ingest", "mdf_ingest"):
        os.environ["PHEVCAL_HOME"] = out
        from phevcal.ingest import ingest

        res = ingest(files, "bench")
        rows = int(res.metrics["rows_in"])
    else:
        raise SystemExit(f"unknown mode {mode}")
    secs = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB
    return {"seconds": secs, "rows": rows, "peak_rss_mb": peak_mb}


def measure(mode: str, files: list[Path], work: Path) -> dict:
    out = work / f"out_{mode}"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r = subprocess.run([sys.executable, __file__, "--_child", mode, "--_out", str(out), *map(str, files)],
                       capture_output=True, text=True, env=env)
    if r.returncode != 0:
        raise SystemExit(f"{mode} failed:\n{r.stderr[-3000:]}")
    res = json.loads(r.stdout.strip().splitlines()[-1])
    mb = sum(f.stat().st_size for f in files) / 1e6
    res.update(mb_in=mb, mb_per_s=mb / res["seconds"], rows_per_s=res["rows"] / res["seconds"])
    shutil.rmtree(out, ignore_errors=True)
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--size-mb", type=float, default=500.0, help="total size of each format's files (default 500)")
    ap.add_argument("--files", type=int, default=10, help="number of files per format (default 10)")
    ap.add_argument("--formats", default="csv,mdf", help="csv,mdf (default both)")
    ap.add_argument("--work", type=Path, default=None, help="scratch directory (default: a temp dir, removed)")
    ap.add_argument("--json", action="store_true", help="print the results as JSON on stdout")
    ap.add_argument("--_child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--_out", default=None, help=argparse.SUPPRESS)
    ap.add_argument("paths", nargs="*", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a._child:
        print(json.dumps(_child(a._child, a.paths, a._out)))
        return
    work = a.work or Path(tempfile.mkdtemp(prefix="bench_ingest."))
    results = {"size_mb": a.size_mb, "files": a.files, "base_logs": [str(s) for s in _base_logs()[0]]}
    try:
        for fmt in a.formats.split(","):
            t0 = time.perf_counter()
            files = make_files(work / fmt, a.size_mb, a.files, fmt)
            sys.stderr.write(f"{fmt}: wrote {len(files)} files, {sum(f.stat().st_size for f in files) / 1e6:.0f} MB "
                             f"in {time.perf_counter() - t0:.1f} s\n")
            raw = measure(f"{fmt}_raw", files, work)
            ing = measure(f"{fmt}_ingest", files, work)
            results[fmt] = {"raw": raw, "ingest": ing, "ratio_ingest_over_raw": ing["seconds"] / raw["seconds"]}
            sys.stderr.write(f"{fmt}: raw {raw['mb_per_s']:.1f} MB/s {raw['rows_per_s']:.3g} rows/s "
                             f"(peak {raw['peak_rss_mb']:.0f} MB); ingest {ing['mb_per_s']:.1f} MB/s "
                             f"{ing['rows_per_s']:.3g} rows/s (peak {ing['peak_rss_mb']:.0f} MB); "
                             f"ratio {results[fmt]['ratio_ingest_over_raw']:.2f} (goal <= 2)\n")
            shutil.rmtree(work / fmt, ignore_errors=True)
    finally:
        if a.work is None:
            shutil.rmtree(work, ignore_errors=True)
    if a.json:
        print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
