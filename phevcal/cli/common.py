"""Shared CLI plumbing: error handling, --json output, progress to stderr.

Every command that prints results takes ``--json``: then it prints one JSON document on
stdout and nothing else there (progress and logs go to stderr).
"""

from __future__ import annotations

import functools
import json
import sys

import numpy as np
import typer

from phevcal.errors import NotBuiltError, PhevcalError

JSON_OPT = typer.Option(False, "--json", help="Print the results as one JSON document on stdout.")


def _default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        f = float(o)
        return None if not np.isfinite(f) else f
    if isinstance(o, np.ndarray):
        return o.tolist()
    if hasattr(o, "model_dump"):
        return o.model_dump()
    return str(o)


def _clean(o):
    if isinstance(o, float) and not np.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    return o


def dumps(obj) -> str:
    return json.dumps(_clean(obj), default=_default, indent=2, allow_nan=False)


def emit(result, as_json: bool, human=None) -> None:
    """Print ``result`` as JSON (stdout) or through ``human(result)``."""
    if as_json:
        sys.stdout.write(dumps(result) + "\n")
    elif human is not None:
        human(result)
    else:
        sys.stdout.write(dumps(result) + "\n")


def log(msg: str) -> None:
    """Progress / log line: always stderr so that --json stdout stays clean."""
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


def handle_errors(fn):
    """Turn PhevcalError into a one-line message on stderr and a non-zero exit code."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except PhevcalError as e:
            typer.echo(f"error: {e}", err=True)
            raise typer.Exit(code=e.exit_code)

    return wrapper


def not_built(command: str, issue: int):
    raise NotBuiltError(f"'phevcal {command}' is not built yet (tracked in issue #{issue})",
                        fix="see README.md for the commands that work today")
