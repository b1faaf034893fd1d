"""Control payloads (``ctl/<what>``) as a robot accepts them: validated, with bounds.

Why: defence in depth. The router's access control lets only the orchestrator put on
``ctl/**``, but a robot must still never fail on a payload: anything malformed, of the
wrong type or out of bounds (a horizon of ``1e400``, ``-1``, ``true``, a link key that
names no link, a drop rate of 7, a nesting bomb) is refused here, as None, and the robot
goes on. ``parse_control`` never raises.
"""

from __future__ import annotations

import json
import math
from dataclasses import fields

from swarm.links import LinkSpec, parse_link_key

#: The largest horizon, robot id or iteration: the wire header's u32 iteration.
MAX_INDEX = 2**32 - 1
#: A control payload is small JSON; anything larger is refused unread.
MAX_PAYLOAD_BYTES = 1 << 20
#: A link picture lists at most this many entries (down links, timed changes).
MAX_ENTRIES = 1 << 16
MAX_REASON = 200

_KINDS = ("start", "horizon", "stop", "links", "final", "arrivals")
_SPEC = {f.name: f.type for f in fields(LinkSpec)}


def _index(v) -> int | None:
    """A non-negative integer within bounds (JSON true is no integer), else None."""
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= MAX_INDEX:
        return None
    return v


def _spec_values(values) -> dict | None:
    """The fields of a timed link change, each of its own type and range."""
    if not isinstance(values, dict) or len(values) > len(_SPEC):
        return None
    out = {}
    for k, v in values.items():
        kind = _SPEC.get(k)
        if kind is None:
            return None
        if kind in ("bool", bool):
            ok = isinstance(v, bool)
        elif kind in ("str", str):
            ok = isinstance(v, str) and len(v) <= 32
        elif kind in ("int", int):
            ok = _index(v) is not None
        else:
            ok = (isinstance(v, (int, float)) and not isinstance(v, bool)
                  and math.isfinite(v) and abs(v) <= 1e12)
        if not ok:
            return None
        out[k] = v
    try:
        LinkSpec.from_dict(out)          # the ranges (probabilities, delays >= 0...)
    except (TypeError, ValueError, OverflowError):
        return None
    return out


def link_state(body) -> dict | None:
    """``FaultState.link_state()``: ``{"down": [[a, b], ...], "retune": [[key, {...}], ...]}``."""
    if not isinstance(body, dict) or set(body) - {"down", "retune"}:
        return None
    down, retune = body.get("down", []), body.get("retune", [])
    if not isinstance(down, list) or not isinstance(retune, list) or len(down) + len(retune) > MAX_ENTRIES:
        return None
    pairs = []
    for pair in down:
        if not isinstance(pair, list) or len(pair) != 2:
            return None
        a, b = _index(pair[0]), _index(pair[1])
        if a is None or b is None:
            return None
        pairs.append([a, b])
    changes = []
    for entry in retune:
        if not isinstance(entry, list) or len(entry) != 2 or not isinstance(entry[0], str) or len(entry[0]) > 32:
            return None
        try:
            s, r = parse_link_key(entry[0])
        except (ValueError, TypeError, OverflowError):
            return None
        if (s is not None and _index(s) is None) or (r is not None and _index(r) is None):
            return None
        values = _spec_values(entry[1])
        if values is None:
            return None
        changes.append([entry[0], values])
    return {"down": pairs, "retune": changes}


def parse_control(key: str, payload: bytes, robot: int):
    """A ``ctl/<what>`` payload as (what, value), or None when malformed, out of bounds
    or unknown: ("links", link state dict), ("final", whether it lists ``robot``),
    ("start" or "horizon", horizon int), ("stop", reason), ("arrivals", how many of the
    arrival stages its view listed are due)."""
    what = key.rsplit("/", 1)[-1]
    if what not in _KINDS or len(payload) > MAX_PAYLOAD_BYTES:
        return None
    try:
        body = json.loads(payload) if payload else {}
    except (ValueError, RecursionError, TypeError):
        return None
    if not isinstance(body, dict):
        return None
    if what == "links":
        state = link_state(body)
        return None if state is None else (what, state)
    if what == "final":
        robots = body.get("robots", ())
        return what, isinstance(robots, list) and any(r == robot and _index(r) is not None for r in robots)
    if what == "arrivals":
        stage = _index(body.get("stage"))
        return None if stage is None else (what, stage)
    if what == "stop":
        reason = body.get("reason", "orchestrator")
        return what, (reason if isinstance(reason, str) else "orchestrator")[:MAX_REASON]
    horizon = _index(body.get("horizon", 0))
    return None if horizon is None else (what, horizon)
