"""The project's one I/O layer: atomic files (temp file + ``os.replace``), JSON-safe conversion, output
locations checked up front. Every module that writes a result or a run file goes through here."""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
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


def fingerprint(data: Any, length: int = 12) -> str:
    """A short, stable hash of ``data`` (its :func:`jsonable` form as sorted JSON): the key of a resume cache.

    Cached results carry the fingerprint of the configuration that made them; a changed
    configuration gets a new fingerprint, so stale results are never reused.
    """
    blob = json.dumps(jsonable(data), sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:length]


def append_jsonl(fh: Any, record: Mapping[str, Any]) -> None:
    """Append one JSON line (``jsonable``) to an open file and flush: a resumable log of finished work."""
    fh.write(json.dumps(jsonable(record)) + "\n")
    fh.flush()


def read_jsonl(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The records of a JSON-lines file (none if it does not exist); a line cut by an interruption is skipped."""
    p = Path(path)
    if not p.exists():
        return []
    out = []
    with open(p, encoding="utf-8") as fh:
        for line in fh:
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return out


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` via a temporary file in the same directory and ``os.replace``."""
    return atomic_save(lambda tmp: Path(tmp).write_text(text, encoding="utf-8", newline=""), path, suffix=".tmp")


def atomic_save(save: Callable[[str], Any], path: str | os.PathLike, suffix: str = "", durable: bool = False) -> Path:
    """Write ``path`` through ``save(tmp)`` (e.g. an SB3 ``model.save``) and then ``os.replace``.

    ``suffix``: the temporary name's ending, for savers that append one when it is missing
    (SB3 appends ``.zip``). ``durable``: ``fsync`` the file before the rename and the folder
    after it, so that a power loss cannot leave a renamed but empty or truncated file (what a
    later step relies on, e.g. a checkpoint's manifest written after its files).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=suffix)
    os.close(fd)
    try:
        save(tmp)
        os.chmod(tmp, 0o644)
        if durable:
            _fsync(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    if durable:
        _fsync(path.parent)
    return path


def _fsync(path: str | os.PathLike) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_save_figure(fig: Any, path: str | os.PathLike, dpi: int = 110) -> Path:
    """Save a matplotlib figure as PNG via a temporary file in the same directory and ``os.replace``."""
    return atomic_save(lambda tmp: fig.savefig(tmp, dpi=dpi, format="png"), path, suffix=".png")


def check_markers(path: str | os.PathLike, start: str, end: str) -> Path:
    """Check, before any work, that ``path`` exists and has the generated-section markers."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise OSError(f"cannot read {path}: {exc.strerror or exc}") from None
    if start not in text or end not in text:
        raise ValueError(f"{path} has no generated-section markers ({start!r} ... {end!r})")
    return path


def replace_between_markers(path: str | os.PathLike, start: str, end: str, body: str) -> Path:
    """Replace the text between the lines ``start`` and ``end`` of a file with ``body`` (atomically)."""
    path = check_markers(path, start, end)
    head, rest = path.read_text().split(start, 1)
    _, tail = rest.split(end, 1)
    return atomic_write_text(path, head + start + "\n" + body.strip() + "\n" + end + tail)


def markdown_table(
    header: Sequence[str],
    rows: Sequence[Sequence[Any]],
    right: Sequence[bool] | bool | None = None,
    *,
    tight: bool = False,
    pad_first: bool = False,
) -> str:
    """A Markdown table: ``header`` and ``rows`` of cells (strings as they are, other values with ``str``).

    ``right[j]``: column ``j`` is right-aligned (``---:``); a bool: every column alike; default: every
    column but the first. ``tight``: separator cells without spaces (``|---|---:|``). ``pad_first``:
    the first column left-justified to its widest cell, its separator as many dashes. The project's
    one table writer: every generated table goes through here (rows printed one by one use
    :func:`markdown_row`).
    """
    n = len(header)
    if right is None or isinstance(right, bool):
        right = [j > 0 for j in range(n)] if right is None else [right] * n
    for r in rows:
        if len(r) != n:
            raise ValueError(f"a table row has {len(r)} cells, the header {n}: {r!r}")
    width = max((len(str(r[0])) for r in (header, *rows)), default=0) if pad_first and n else 0
    seps = [("---:" if a else "---") for a in right]
    if pad_first and n:
        seps[0] = "-" * width
    sep = "|" + "".join(f"{c}|" for c in seps) if tight else markdown_row(seps)
    lines = [markdown_row(header, width), sep] + [markdown_row(r, width) for r in rows]
    return "\n".join(lines)


def markdown_row(cells: Sequence[Any], pad_first: int = 0) -> str:
    """One line ``| a | b |`` of :func:`markdown_table` (``pad_first``: the first cell's width)."""
    out = [c if isinstance(c, str) else str(c) for c in cells]
    if pad_first and out:
        out[0] = f"{out[0]:<{pad_first}}"
    return "| " + " | ".join(out) + " |"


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


def _first_missing(path: Path) -> Path | None:
    """The top-most ancestor of ``path`` (or ``path`` itself) that does not exist yet."""
    missing = None
    for p in (path, *path.parents):
        if p.exists():
            break
        missing = p
    return missing


def prepare_out(path: str | os.PathLike) -> Path:
    """Create the output directory ``path`` if needed and check that a file can be written in it.

    Raises an ``OSError`` naming the path (before any measurement, so nothing is lost at the write).
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OSError(f"output directory {p} is not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OSError(f"cannot create output directory {p}: {exc.strerror or exc}") from None
    try:
        fd, probe = tempfile.mkstemp(dir=p, prefix=".dopcbf-write-test-")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OSError(f"output directory {p} is not writable: {exc.strerror or exc}") from None
    return p


def prepare_out_file(path: str | os.PathLike) -> Path:
    """:func:`prepare_out` for the directory of the output file ``path``; ``path`` must not be a directory."""
    p = Path(path)
    if p.is_dir():
        raise OSError(f"output file {p} is a directory")
    prepare_out(p.parent if str(p.parent) else Path("."))
    return p


@contextlib.contextmanager
def removed_on_error(*paths: str | os.PathLike | None) -> Iterator[None]:
    """Remove what a failing command created: those of ``paths`` (and their new parents) that did not exist.

    Only on an error: an interrupted (Ctrl-C) command keeps its partial, resumable state, and a
    directory that existed before the command is never removed.
    """
    created = [m for p in paths if p is not None and (m := _first_missing(Path(p).absolute())) is not None]
    try:
        yield
    except Exception:
        for p in created:
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            elif p.exists():
                p.unlink()
        raise
