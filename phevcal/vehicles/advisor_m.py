"""Read numeric arrays out of ADVISOR component files (MATLAB ``.m`` text).

Only what the vendored files use is understood: ``name = [ ... ] * expr;`` where the bracket holds
a numeric matrix (rows split by newlines or ``;``, ``...`` continuations, ``%`` comments) and the
scalar factors before/after it are numbers, ``pi``, or names assigned earlier in the file as plain
numbers (``lbft2Nm=1.356;``), plus ``ones(r,c)*(x)``. Anything else raises PhevcalError naming the
variable, so a changed source file fails loudly instead of being misread.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from phevcal.errors import PhevcalError

_NUM = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")


def _strip_comments(text: str) -> str:
    out = []
    for line in text.splitlines():
        i = line.find("%")
        if i >= 0:
            line = line[:i]
        out.append(line)
    return "\n".join(out)


def _statement(text: str, name: str) -> str | None:
    """The right-hand side of the LAST top-level assignment ``name = ...;`` (brackets balanced)."""
    rhs = None
    for m in re.finditer(rf"(?m)(?<![\w.]){re.escape(name)}\s*=(?!=)", text):
        i, depth = m.end(), 0
        j = i
        while j < len(text):
            c = text[j]
            if c == "[" or c == "(":
                depth += 1
            elif c == "]" or c == ")":
                depth -= 1
            elif (c == ";" or (c == "\n")) and depth == 0:
                if text[i:j].strip():
                    break
            j += 1
        rhs = text[i:j].strip()
    return rhs


def _matrix(body: str, file, name) -> np.ndarray:
    body = body.replace("...", " ")
    rows = [r for r in re.split(r"[;\n]", body) if r.strip()]
    data = []
    for r in rows:
        vals = [v for v in re.split(r"[\s,]+", r.strip()) if v]
        for v in vals:
            if not _NUM.match(v):
                raise PhevcalError(f"cannot read matrix element {v!r}", file=file, channel=name,
                                   fix="only numeric ADVISOR matrices are supported")
        data.append([float(v) for v in vals])
    widths = {len(r) for r in data}
    if len(widths) != 1:
        raise PhevcalError(f"ragged matrix (row widths {sorted(widths)})", file=file, channel=name,
                           fix="check the source file")
    a = np.array(data)
    return a[0] if a.shape[0] == 1 else a


def read_advisor_m(path: str | Path, names: list[str]) -> dict[str, np.ndarray | float]:
    """Evaluate the named assignments of an ADVISOR ``.m`` file into numpy arrays / floats."""
    path = Path(path)
    text = _strip_comments(path.read_text(errors="replace"))
    scalars: dict[str, float] = {"pi": math.pi}
    for m in re.finditer(r"(?m)^\s*(\w+)\s*=\s*([+-]?[\d.]+(?:[eE][+-]?\d+)?)\s*;", text):
        scalars.setdefault(m.group(1), float(m.group(2)))
    out: dict[str, np.ndarray | float] = {}
    for name in names:
        rhs = _statement(text, name)
        if rhs is None:
            raise PhevcalError("variable not found", file=path, channel=name, fix="check the ADVISOR file")
        out[name] = _eval(rhs, scalars, path, name)
    return out


def _eval(rhs: str, scalars: dict, file, name):
    arrays: dict[str, np.ndarray] = {}

    def sub_matrix(m):
        key = f"__m{len(arrays)}"
        arrays[key] = _matrix(m.group(1), file, name)
        return key

    expr = re.sub(r"\[(.*?)\]", sub_matrix, rhs, flags=re.S)

    def sub_ones(m):
        key = f"__m{len(arrays)}"
        arrays[key] = np.ones((int(m.group(1)), int(m.group(2)))).squeeze()
        return key

    expr = re.sub(r"ones\(\s*(\d+)\s*,\s*(\d+)\s*\)", sub_ones, expr)
    expr = " ".join(expr.split())
    tokens = re.findall(r"[A-Za-z_]\w*", expr)
    ns = {}
    for t in tokens:
        if t in arrays:
            ns[t] = arrays[t]
        elif t in scalars:
            ns[t] = scalars[t]
        else:
            raise PhevcalError(f"unsupported name {t!r} in expression {rhs[:60]!r}", file=file,
                               channel=name, fix="only numbers, pi and numeric constants are supported")
    if not re.fullmatch(r"[\w\s.*/+\-()]*", expr):
        raise PhevcalError(f"unsupported expression {rhs[:60]!r}", file=file, channel=name,
                           fix="only products/quotients of matrices and numbers are supported")
    expr = expr.replace(".*", "*").replace("./", "/")
    val = eval(expr, {"__builtins__": {}}, ns)  # noqa: S307 -- restricted to the names checked above
    return float(val) if np.ndim(val) == 0 else np.asarray(val, dtype=float)
