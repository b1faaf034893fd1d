"""The sweep folder's records: the results table and the optimum cache.

``swarm.experiments`` writes them and ``swarm.report`` reads them, so their format lives
here, apart from both:

    results.csv             one row per (size, world, algorithm); columns: RESULT_COLUMNS
    optimum/<size>/<k>.json the optimum of world k of that size, keyed by ``world_hash``
"""

from __future__ import annotations

import csv
import hashlib
import io
from pathlib import Path

from .errors import UserError
from .files import write_atomic

RESULT_COLUMNS = (
    "sweep", "variant", "size", "n_tasks", "world", "seed", "algorithm", "cost",
    "optimal_cost", "percent_optimality", "iterations", "iterations_per_robot", "converged",
    "time_s", "optimal_s", "optimal_status",
)

_INT_COLS = ("size", "n_tasks", "world", "seed", "iterations")
_FLOAT_COLS = ("cost", "optimal_cost", "percent_optimality", "iterations_per_robot",
               "time_s", "optimal_s")


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def format_rows(rows: list[dict]) -> str:
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    for r in rows:
        wr.writerow([_fmt(r[c]) for c in RESULT_COLUMNS])
    return buf.getvalue()


def parse_row(fields: list[str]) -> dict:
    """One CSV record as typed values; ValueError if it is malformed."""
    if len(fields) != len(RESULT_COLUMNS):
        raise ValueError(f"expected {len(RESULT_COLUMNS)} fields, got {len(fields)}")
    row: dict = dict(zip(RESULT_COLUMNS, fields))
    for c in _INT_COLS:
        row[c] = int(row[c])
    for c in _FLOAT_COLS:
        row[c] = float(row[c])
    if row["converged"] not in ("true", "false"):
        raise ValueError(f"converged: {row['converged']!r}")
    row["converged"] = row["converged"] == "true"
    if not row["algorithm"] or not row["optimal_status"]:
        raise ValueError("empty algorithm or optimal_status")
    return row


def read_results(path: str | Path, *, repair: bool = False) -> tuple[list[dict], int]:
    """Read a results table. Returns (rows, dropped): rows are typed and unique by
    (size, world, algorithm) (the first one wins); a malformed or truncated line (an
    interrupted write leaves the last line without its newline) is dropped. With
    ``repair``, the file is rewritten atomically when anything was dropped, so that the
    next append starts on a clean line."""
    path = Path(path)
    text = path.read_text()
    if not text:
        return [], 0
    lines = text.split("\n")
    complete, tail = lines[:-1], lines[-1]    # tail is "" when the file ends with "\n"
    dropped = 1 if tail else 0
    if not complete:
        header = None
    else:
        header = next(csv.reader([complete[0]]))
    if header is None or tuple(header) != RESULT_COLUMNS:
        if header is None and repair:
            path.write_text("")
            return [], dropped
        raise UserError(f"{path}: not a results table of this version (header "
                        f"{header!r}; expected {','.join(RESULT_COLUMNS)})")
    rows, seen = [], set()
    for line in complete[1:]:
        if not line:
            dropped += 1
            continue
        try:
            row = parse_row(next(csv.reader([line])))
        except (ValueError, StopIteration, csv.Error):
            dropped += 1
            continue
        key = (row["size"], row["world"], row["algorithm"])
        if key in seen:
            dropped += 1
            continue
        seen.add(key)
        rows.append(row)
    if repair and dropped:
        write_atomic(path, ",".join(RESULT_COLUMNS) + "\n" + format_rows(rows))
    return rows, dropped


def world_hash(world) -> str:
    """The optimum cache's key: a hash of the world itself, so that changing the
    generator invalidates the cache."""
    return hashlib.sha256(world.to_json().encode()).hexdigest()


def optimum_path(folder: Path, size: int, k: int) -> Path:
    """Where a sweep folder caches the optimum of world ``k`` of size ``size``."""
    return Path(folder) / "optimum" / str(size) / f"{k}.json"
