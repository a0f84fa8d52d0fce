"""Atomic result files (temp file + ``os.replace``) and JSON-safe conversion."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np


def jsonable(x: Any) -> Any:
    """Plain-JSON version of ``x``: NaN/inf -> None, numpy -> Python, dataclasses -> dicts."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return jsonable(dataclasses.asdict(x))
    if isinstance(x, Mapping):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else None
    return x


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` via a temporary file in the same directory and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600 files; results are meant to be shared
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_save_figure(fig: Any, path: str | os.PathLike, dpi: int = 110) -> Path:
    """Save a matplotlib figure as PNG via a temporary file in the same directory and ``os.replace``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp.png")
    try:
        fig.savefig(tmp, dpi=dpi)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def replace_between_markers(path: str | os.PathLike, start: str, end: str, body: str) -> Path:
    """Replace the text between the lines ``start`` and ``end`` of a file with ``body`` (atomically)."""
    path = Path(path)
    text = path.read_text()
    if start not in text or end not in text:
        raise ValueError(f"{path} has no generated-section markers ({start!r} ... {end!r})")
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    return atomic_write_text(path, head + start + "\n" + body.strip() + "\n" + end + tail)


def atomic_write_json(path: str | os.PathLike, data: Any) -> Path:
    return atomic_write_text(path, json.dumps(jsonable(data), indent=1, sort_keys=True, allow_nan=False) + "\n")


def atomic_write_csv(path: str | os.PathLike, rows: Sequence[Mapping[str, Any]], columns: Sequence[str] | None = None):
    """Rows of dicts -> CSV (``columns`` default: the union of the keys in first-seen order)."""
    if columns is None:
        columns = list(dict.fromkeys(k for r in rows for k in r))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: _cell(r.get(k)) for k in columns})
    return atomic_write_text(path, buf.getvalue())


def _cell(v: Any) -> Any:
    v = jsonable(v)
    if v is None:
        return "nan"
    if isinstance(v, float):
        return repr(v)
    return v


def atomic_write_timeseries_csv(path, runs, columns: Sequence[str]) -> Path:
    """Long-format CSV of several runs' time series: ``run, <columns...>`` (floats with 10 digits)."""
    buf = io.StringIO()
    buf.write(",".join(["run", *columns]) + "\n")
    for name, ts in runs:
        mat = np.column_stack([np.asarray(ts[c], dtype=float) for c in columns])
        body = io.StringIO()
        np.savetxt(body, mat, fmt="%.10g", delimiter=",")
        prefix = f"{name},"
        buf.write("".join(prefix + line + "\n" for line in body.getvalue().splitlines()))
    return atomic_write_text(path, buf.getvalue())
