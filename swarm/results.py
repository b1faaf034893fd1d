"""The sweep folder's records: the results table and the optimum cache.

``swarm.experiments`` writes them and ``swarm.report`` reads them, so their format lives
here, apart from both:

    results.csv             one row per (size, world, algorithm); columns: RESULT_COLUMNS
    optimum/<size>/<k>.json the optimum of world k of that size, keyed by ``world_hash``
    arrivals.csv            a sweep with [[arrivals]]: per arrival, the re-convergence
                            iterations and the churn (columns: ARRIVAL_COLUMNS)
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


#: In a sweep with ``[[arrivals]]`` each algorithm also runs with every task at the start,
#: under its name plus this suffix (the dynamic run's paired static reference).
STATIC_SUFFIX = "/static"

#: A sweep with ``[[arrivals]]``: one row per (size, world, algorithm, arrival).
ARRIVALS_FILE = "arrivals.csv"
ARRIVAL_COLUMNS = ("size", "world", "algorithm", "arrival", "at", "known_tasks",
                   "reconverge_iterations", "churn")


def append_arrivals(path: Path, rows: list[dict]) -> None:
    """Append the per-arrival measures of the dynamic rows among ``rows``."""
    lines = []
    for r in rows:
        for n, a in enumerate(r.get("arrivals") or []):
            lines.append(",".join(str(v) for v in (
                r["size"], r["world"], r["algorithm"], n, a["at"], a["known"],
                a.get("reconverge_iterations", ""), a.get("churn", ""))))
    if not lines:
        return
    new = not path.exists() or path.stat().st_size == 0
    with open(path, "a") as fh:
        if new:
            fh.write(",".join(ARRIVAL_COLUMNS) + "\n")
        fh.write("\n".join(lines) + "\n")


def read_arrivals(path: Path) -> list[dict]:
    """The per-arrival rows (the last of duplicates, which a resumed world writes again);
    damaged lines are skipped. ``reconverge_iterations`` is None where the run never
    settled after that arrival."""
    out: dict[tuple, dict] = {}
    try:
        text = Path(path).read_text()
    except OSError:
        return []
    for line in text.splitlines()[1:]:
        f = line.split(",")
        if len(f) != len(ARRIVAL_COLUMNS):
            continue
        try:
            row = {"size": int(f[0]), "world": int(f[1]), "algorithm": f[2], "arrival": int(f[3]),
                   "at": int(f[4]), "known_tasks": int(f[5]),
                   "reconverge_iterations": int(f[6]) if f[6] else None,
                   "churn": int(f[7]) if f[7] else None}
        except ValueError:
            continue
        out[(row["size"], row["world"], row["algorithm"], row["arrival"])] = row
    return list(out.values())
