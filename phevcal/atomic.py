"""Atomic writes: write to a temporary path beside the target, then rename.

An interrupted or failed write leaves nothing behind (never a half-written artifact).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike, *, overwrite: bool = False):
    """Yield a temporary file path; on success rename it to ``target``.

    >>> with atomic_path("out.parquet") as tmp:
    ...     df.to_parquet(tmp)
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    if target.exists() and not overwrite:
        from phevcal.errors import PhevcalError
        raise PhevcalError("output exists and would be overwritten", file=target,
                           fix="choose another --out path or remove the file first")
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


@contextlib.contextmanager
def atomic_dir(target: str | os.PathLike):
    """Yield a temporary directory; on success rename it to ``target`` (which must not exist)."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    if target.exists():
        from phevcal.errors import PhevcalError
        raise PhevcalError("output directory exists and would be overwritten", file=target,
                           fix="choose another output directory or remove it first")
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    try:
        yield tmp
        os.rename(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_text_atomic(target, text: str, *, overwrite: bool = True) -> Path:
    with atomic_path(target, overwrite=overwrite) as tmp:
        Path(tmp).write_text(text)
    return Path(target)
