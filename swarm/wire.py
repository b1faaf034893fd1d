"""The emulator's wire format, in the core so that robot, orchestrator and tests share it.

Every Zenoh payload on ``swarm/<run>/robot/<i>/bids`` and ``.../state`` is a *frame*:
a fixed little-endian header, two short strings, then named raw arrays. It is compact
(a 120-task bid message is ~2 KB, no text), exact (float64 travels as its bytes, so
``inf``, ``-inf`` and ``nan`` survive bit for bit; an int64 array whose values fit in 32
bits travels as int32, see below) and cheap to parse (``numpy.frombuffer``), which matters
at 120 robots x 120 tasks where a round moves ~14 000 messages through one router.

Layout (all integers little-endian)::

    off  size  field
      0     4  magic            b"SWRM"
      4     1  wire version     WIRE_VERSION (layout of this frame)
      5     1  message version  swarm.algorithms.protocol.MESSAGE_VERSION ("v")
      6     1  kind             1 = bids, 2 = state
      7     1  flags            bit 0: final state (robot is exiting); bit 1: settled
                               (asynchronous mode: the robot detected convergence)
      8     4  sender           u32 robot id ("sender")
     12     8  round            i64, the algorithm's own round ("round")
     20     4  iteration        u32, the synchroniser's iteration index (0-based)
     24     1  len(run)         u8
     25     1  len(alg)         u8
     26     1  n_arrays         u8
     27     1  reserved         0
     28        run (ASCII), alg (ASCII)
               n_arrays x { u8 len(name), name, u8 dtype ('d' float64 | 'q' int64 |
                            'l' int64 sent as int32), u8 ndim, ndim x u32 dims, raw data }
    the frame must end exactly after the last array.

Why 'l': a bid copy's integers (winners, epochs) are small, and every byte of a copy is
moved about a million times per st_120 run (encrypted and decrypted on TLS links), so
they travel in half the space: int32, with the int64 maximum (``NO_ROBOT``, "nobody")
sent as the int32 maximum and read back as the int64 one. An array with any other value
outside int32 travels as 'q'. Decoded, every integer array is int64 again.

A bid frame's arrays are the algorithm's message fields, checked on receipt against
``Algorithm.message_schema(n_tasks, n_robots, max_tasks)`` (names, dtypes and shapes all equal).
A state frame carries ``path`` (int64 task ids), ``counters`` (int64, order
``STATE_COUNTERS``), ``ckey`` (int64 x 2: a 128-bit BLAKE2b digest of the robot's
``convergence_key``, what the convergence test compares between iterations) and
optionally ``y`` (float64 winning bids as the robot sees them).

``decode_*`` raise ``WireError`` for anything malformed, oversized, of another version,
of a foreign run, of another algorithm, or whose sender does not match the key it came
on. Receivers count and drop those; nothing here ever lets a bad payload crash a robot.
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from swarm.algorithms.protocol import MESSAGE_VERSION, Bids

MAGIC = b"SWRM"
WIRE_VERSION = 2
KIND_BIDS = 1
KIND_STATE = 2
FLAG_FINAL = 1
FLAG_SETTLED = 2
#: Default upper bound on a frame (a 1000-task bid frame is ~16 KB).
MAX_FRAME_BYTES = 4 * 1024 * 1024
MAX_NDIM = 4

_HEADER = struct.Struct("<4sBBBBIqIBBBB")
#: where a frame's iteration field lies (header offset 20, u32), for a check before decoding
ITERATION_BYTES = slice(20, 24)
_DTYPES = {ord("d"): np.dtype("<f8"), ord("q"): np.dtype("<i8"), ord("l"): np.dtype("<i4")}
_I32 = np.dtype("<i4")
_I32_MAX, _I64_MAX = np.int32(np.iinfo(np.int32).max), np.int64(np.iinfo(np.int64).max)


def narrow(arr: np.ndarray) -> np.ndarray | None:
    """An int64 array as the int32 it travels as ('l'), or None where a value does not fit."""
    nobody = arr == _I64_MAX
    if arr.size and (int(arr.min()) < -_I32_MAX - 1 or int(np.where(nobody, 0, arr).max()) >= _I32_MAX):
        return None
    return np.where(nobody, _I32_MAX, arr).astype(_I32)


def widen(arr: np.ndarray) -> np.ndarray:
    """An 'l' array (int32) back as the int64 array it was sent from."""
    return np.where(arr == _I32_MAX, _I64_MAX, arr)


def _as_sent(arr: np.ndarray) -> np.ndarray:
    """A field viewed in a frame as the sender's array: int32 widened, floats as they are."""
    return widen(arr) if arr.dtype == _I32 else arr

#: Order of the ``counters`` array of a state frame.
STATE_COUNTERS = ("messages_sent", "messages_received", "messages_dropped", "messages_invalid",
                  "messages_stale", "pid", "vmhwm_kb", "vmrss_kb", "cpu_ready_ms", "cpu_ms",
                  "messages_lost", "messages_link_in", "messages_resent", "activations",
                  "period_ms_max")
#: ``messages_dropped`` = invalid + stale + lost: every copy not used. ``messages_lost``:
#: copies the emulated link (``swarm.links``) discarded, out of ``messages_link_in`` copies
#: that reached the receiver's link model. ``messages_resent``: retransmissions (included
#: in ``messages_sent``). ``period_ms_max``: the longest activation period an asynchronous
#: robot kept (its scenario's, stretched while the host could not carry it:
#: ``robot_agent.pacing``).


class WireError(ValueError):
    """A payload that must be dropped (and counted) by its receiver."""


@dataclass
class Frame:
    kind: int
    version: int
    sender: int
    round: int
    iteration: int
    flags: int
    run: str
    alg: str
    arrays: dict[str, np.ndarray] = field(default_factory=dict)

    def message(self) -> dict:
        """The core's plain message (``RobotMachine.consensus`` takes these)."""
        return {"v": self.version, "alg": self.alg, "run": self.run, "sender": self.sender,
                "round": self.round, "fields": self.arrays}

    @property
    def final(self) -> bool:
        return bool(self.flags & FLAG_FINAL)

    @property
    def settled(self) -> bool:
        return bool(self.flags & FLAG_SETTLED)

    def counters(self) -> dict[str, int]:
        c = self.arrays.get("counters")
        if c is None:
            return {}
        return {name: int(v) for name, v in zip(STATE_COUNTERS, c.tolist())}

    def ckey(self) -> bytes | None:
        k = self.arrays.get("ckey")
        return None if k is None else k.astype("<i8").tobytes()

    def path(self) -> tuple[int, ...]:
        p = self.arrays.get("path")
        return () if p is None else tuple(int(j) for j in p.tolist())


def _ascii(name: str, value: str) -> bytes:
    try:
        b = value.encode("ascii")
    except UnicodeEncodeError:
        raise WireError(f"{name} must be ASCII: {value!r}") from None
    if len(b) > 255:
        raise WireError(f"{name} longer than 255 bytes")
    return b


def encode(kind: int, *, run: str, alg: str, sender: int, round: int, iteration: int,
           arrays: Mapping[str, object], flags: int = 0,
           version: int = MESSAGE_VERSION) -> bytes:
    """One frame; ``arrays`` values are anything ``numpy.asarray`` takes (float64/int64)."""
    run_b, alg_b = _ascii("run", run), _ascii("alg", alg)
    parts = [_HEADER.pack(MAGIC, WIRE_VERSION, version, kind, flags, int(sender), int(round),
                          int(iteration), len(run_b), len(alg_b), len(arrays), 0), run_b, alg_b]
    for name, value in arrays.items():
        arr = np.asarray(value)
        if arr.dtype.kind == "f":
            arr = arr.astype("<f8", copy=False)
        elif arr.dtype.kind in "iub":
            arr = arr.astype("<i8", copy=False)
        elif arr.size == 0:
            arr = arr.astype("<i8")
        else:
            raise WireError(f"array {name!r}: unsupported dtype {arr.dtype}")
        if arr.ndim > MAX_NDIM:
            raise WireError(f"array {name!r}: more than {MAX_NDIM} dimensions")
        code = "d" if arr.dtype.kind == "f" else "q"
        if code == "q" and (small := narrow(arr)) is not None:
            code, arr = "l", small
        nb = _ascii("array name", name)
        parts.append(struct.pack(f"<B{len(nb)}sBB{arr.ndim}I", len(nb), nb, ord(code),
                                 arr.ndim, *arr.shape))
        parts.append(np.ascontiguousarray(arr).tobytes())
    return b"".join(parts)


def decode(buf: bytes, *, max_bytes: int = MAX_FRAME_BYTES) -> Frame:
    """Parse a frame, checking only its structure (see the ``decode_*`` helpers)."""
    if not isinstance(buf, (bytes, bytearray, memoryview)):
        raise WireError("payload is not bytes")
    n = len(buf)
    if n > max_bytes:
        raise WireError(f"oversized frame: {n} > {max_bytes} bytes")
    if n < _HEADER.size:
        raise WireError(f"truncated frame: {n} bytes")
    (magic, wire_v, msg_v, kind, flags, sender, rnd, iteration, lrun, lalg, narr,
     _res) = _HEADER.unpack_from(buf, 0)
    if magic != MAGIC:
        raise WireError("bad magic")
    if wire_v != WIRE_VERSION:
        raise WireError(f"wire version {wire_v}, expected {WIRE_VERSION}")
    if msg_v != MESSAGE_VERSION:
        raise WireError(f"message version {msg_v}, expected {MESSAGE_VERSION}")
    off = _HEADER.size
    if off + lrun + lalg > n:
        raise WireError("truncated strings")
    try:
        run = bytes(buf[off:off + lrun]).decode("ascii")
        alg = bytes(buf[off + lrun:off + lrun + lalg]).decode("ascii")
    except UnicodeDecodeError:
        raise WireError("non-ASCII run or algorithm") from None
    off += lrun + lalg
    arrays: dict[str, np.ndarray] = {}
    for _ in range(narr):
        if off + 1 > n:
            raise WireError("truncated array header")
        ln = buf[off]
        off += 1
        if off + ln + 2 > n:
            raise WireError("truncated array header")
        try:
            name = bytes(buf[off:off + ln]).decode("ascii")
        except UnicodeDecodeError:
            raise WireError("non-ASCII array name") from None
        off += ln
        code, ndim = buf[off], buf[off + 1]
        off += 2
        dtype = _DTYPES.get(code)
        if dtype is None:
            raise WireError(f"array {name!r}: unknown dtype code {code}")
        if ndim > MAX_NDIM or off + 4 * ndim > n:
            raise WireError(f"array {name!r}: bad shape")
        shape = struct.unpack_from(f"<{ndim}I", buf, off)
        off += 4 * ndim
        count = 1
        for d in shape:
            count *= d
        size = count * dtype.itemsize
        if off + size > n:
            raise WireError(f"array {name!r}: truncated data")
        if name in arrays:
            raise WireError(f"array {name!r} twice")
        arr = np.frombuffer(buf, dtype=dtype, count=count, offset=off).reshape(shape)
        arrays[name] = widen(arr) if dtype == _I32 else arr.astype(dtype.newbyteorder("="), copy=True)
        off += size
    if off != n:
        raise WireError(f"{n - off} trailing bytes")
    return Frame(kind=kind, version=msg_v, sender=sender, round=rnd, iteration=iteration,
                 flags=flags, run=run, alg=alg, arrays=arrays)


def _check(frame: Frame, kind: int, run: str, sender: int | None, alg: str | None) -> None:
    if frame.kind != kind:
        raise WireError(f"kind {frame.kind}, expected {kind}")
    if frame.run != run:
        raise WireError(f"foreign run {frame.run!r}")
    if sender is not None and frame.sender != sender:
        raise WireError(f"sender {frame.sender} does not match key (robot {sender})")
    if alg is not None and frame.alg != alg:
        raise WireError(f"algorithm {frame.alg!r}, expected {alg!r}")


# -- bids ------------------------------------------------------------------------------

def encode_bids(message: Mapping, iteration: int) -> bytes:
    """A core message (``RobotMachine.outgoing``) as a bid frame."""
    return encode(KIND_BIDS, run=message["run"], alg=message["alg"], sender=message["sender"],
                  round=message["round"], iteration=iteration, arrays=message["fields"],
                  version=message.get("v", MESSAGE_VERSION))


def decode_bids(buf: bytes, *, run: str, alg: str, sender: int,
                schema: Mapping[str, tuple], max_bytes: int = MAX_FRAME_BYTES) -> Frame:
    """Parse and validate a neighbour's bid frame against the algorithm's message schema
    (integer fields within the 32 bits ``BidLayout`` sends them in)."""
    frame = decode(buf, max_bytes=max_bytes)
    _check(frame, KIND_BIDS, run, sender, alg)
    if set(frame.arrays) != set(schema):
        raise WireError(f"fields {sorted(frame.arrays)}, expected {sorted(schema)}")
    for name, (dtype, shape) in schema.items():
        arr = frame.arrays[name]
        if np.dtype(dtype) != arr.dtype or tuple(shape) != arr.shape:
            raise WireError(f"field {name!r}: {arr.dtype}{arr.shape}, expected "
                            f"{np.dtype(dtype)}{tuple(shape)}")
        if arr.dtype.kind == "i" and narrow(arr) is None:
            raise WireError(f"field {name!r}: a value outside 32 bits")
    return frame


# -- state -----------------------------------------------------------------------------

def encode_state(*, run: str, alg: str, sender: int, iteration: int, round: int,
                 path, counters: Mapping[str, int], y=None, ckey: bytes | None = None,
                 final: bool = False, settled: bool = False) -> bytes:
    arrays = {"path": np.asarray(list(path), dtype=np.int64),
              "counters": np.array([int(counters.get(k, 0)) for k in STATE_COUNTERS], dtype=np.int64)}
    if ckey is not None:
        arrays["ckey"] = np.frombuffer(digest(ckey), dtype="<i8")
    if y is not None:
        arrays["y"] = np.asarray(y, dtype=np.float64)
    return encode(KIND_STATE, run=run, alg=alg, sender=sender, round=round, iteration=iteration,
                  arrays=arrays, flags=(FLAG_FINAL if final else 0) | (FLAG_SETTLED if settled else 0))


def decode_state(buf: bytes, *, run: str, sender: int | None = None,
                 max_bytes: int = MAX_FRAME_BYTES) -> Frame:
    frame = decode(buf, max_bytes=max_bytes)
    _check(frame, KIND_STATE, run, sender, None)
    p, c = frame.arrays.get("path"), frame.arrays.get("counters")
    if p is None or p.ndim != 1 or p.dtype.kind != "i":
        raise WireError("state: bad path")
    if c is None or c.shape != (len(STATE_COUNTERS),) or c.dtype.kind != "i":
        raise WireError("state: bad counters")
    y = frame.arrays.get("y")
    if y is not None and (y.ndim != 1 or y.dtype.kind != "f"):
        raise WireError("state: bad y")
    k = frame.arrays.get("ckey")
    if k is not None and k.shape != (2,):
        raise WireError("state: bad ckey")
    return frame


def digest(data: bytes) -> bytes:
    """16 bytes that identify ``data`` (the convergence key's repr)."""
    return hashlib.blake2b(data, digest_size=16).digest()


class BidLayout:
    """The fixed layout of valid bid frames of one run, algorithm and schema: check
    frames, stack them, encode them, fast.

    A valid bid frame has a fixed layout: only ``sender``, ``round``, ``iteration`` and
    the array data vary. ``check`` compares the fixed bytes with a template; a frame that
    does not match it byte for byte (other field order, flags, anything malformed) goes
    through ``decode_bids``, so both accept the same frames with the same result, and is
    returned re-encoded in the template's layout.

    A robot receives about a hundred frames per iteration at 120 robots, so it does not
    decode them one by one: ``check`` validates a frame, and ``stack`` turns the frames
    of one consensus step into the core's ``Bids`` with a handful of numpy operations,
    however many there are.
    """

    def __init__(self, *, run: str, alg: str, schema: Mapping[str, tuple],
                 max_bytes: int = MAX_FRAME_BYTES):
        self.run, self.alg, self.schema, self.max_bytes = run, alg, schema, max_bytes
        arrays = {name: np.zeros(shape, dtype=dtype) for name, (dtype, shape) in schema.items()}
        tmpl = encode(KIND_BIDS, run=run, alg=alg, sender=0, round=0, iteration=0, arrays=arrays)
        self.size = len(tmpl)
        # fixed spans: [0, 8) and from 24 up to each array's data, between the arrays
        spans, self.fields = [(0, 8)], []
        off = _HEADER.size + len(run.encode()) + len(alg.encode())
        start = 24
        for name, (dtype, shape) in schema.items():
            off += 1 + len(name.encode()) + 2 + 4 * len(shape)
            spans.append((start, off))
            count = int(np.prod(shape, dtype=np.int64)) if len(shape) else 1
            sent_as = _I32 if np.dtype(dtype).kind == "i" else np.dtype(dtype).newbyteorder("<")
            self.fields.append((name, sent_as, count, off, tuple(shape)))
            off += sent_as.itemsize * count
            start = off
        self.spans = tuple((a, b, tmpl[a:b]) for a, b in spans if b > a)
        self._pieces = [tmpl[a:b] for a, b, _ in self.spans[1:]]     # headers of the arrays
        self._head = tmpl[:8]
        self._srt = struct.Struct("<IqI")
        # one frame as a numpy record: ``stack`` views many frames at once
        names, formats, offsets = ["sender", "round"], ["<u4", "<i8"], [8, 12]
        for name, dt, _, off, shape in self.fields:
            names.append(name)
            formats.append((dt, shape) if shape else dt)
            offsets.append(off)
        self._record = np.dtype({"names": names, "formats": formats, "offsets": offsets,
                                 "itemsize": self.size})
        self._header = np.dtype({"names": ["sender", "round", "iteration"],
                                 "formats": ["<u4", "<i8", "<u4"], "offsets": [8, 12, 20],
                                 "itemsize": self.size})
        self._fixed_at = np.concatenate([np.arange(a, b) for a, b, _ in self.spans])
        self._fixed = np.frombuffer(tmpl, np.uint8)[self._fixed_at]

    def decode(self, buf: bytes, sender: int) -> Frame:
        """The frame (float arrays viewed in place, read-only), as ``decode_bids`` would give."""
        rnd, iteration, buf = self.check(buf, sender)
        arrays = {name: _as_sent(np.frombuffer(buf, dtype=dt, count=count, offset=off).reshape(shape))
                  for name, dt, count, off, shape in self.fields}
        return Frame(kind=KIND_BIDS, version=MESSAGE_VERSION, sender=sender, round=rnd,
                     iteration=iteration, flags=0, run=self.run, alg=self.alg, arrays=arrays)

    def check(self, buf: bytes, sender: int) -> tuple[int, int, bytes]:
        """(round, iteration, the frame in the template's layout) of a valid bid frame
        from ``sender``; raises ``WireError`` as ``decode_bids`` does."""
        if len(buf) == self.size:       # the fixed bytes, then sender, round, iteration
            for a, b, t in self.spans:
                if buf[a:b] != t:
                    break
            else:
                sent_by, rnd, iteration = self._srt.unpack_from(buf, 8)
                if sent_by == sender:
                    return rnd, iteration, buf
        f = decode_bids(buf, run=self.run, alg=self.alg, sender=sender, schema=self.schema,
                        max_bytes=self.max_bytes)
        return f.round, f.iteration, self.encode(sender, f.round, f.iteration, f.arrays)

    def check_many(self, bufs: list[bytes], senders: list[int]) -> list:
        """``check`` of many frames at once: per frame (round, iteration, frame), or the
        ``WireError`` it raises. Frames in the template's layout are compared with it in
        one numpy operation; the others go through ``check`` one by one."""
        n = len(bufs)
        if not n:
            return []
        size = self.size
        if n >= 4 and all(len(b) == size for b in bufs):    # else numpy costs more
            joined = b"".join(bufs)
            head = np.frombuffer(joined, dtype=self._header)
            rows = np.frombuffer(joined, np.uint8).reshape(n, size)
            good = ((rows[:, self._fixed_at] == self._fixed).all(axis=1)
                    & (head["sender"] == np.asarray(senders))).tolist()
            rounds, iterations = head["round"].tolist(), head["iteration"].tolist()
        else:
            good = [False] * n
        out = []
        for i, ok in enumerate(good):
            if ok:
                out.append((rounds[i], iterations[i], bufs[i]))
                continue
            try:
                out.append(self.check(bufs[i], senders[i]))
            except WireError as exc:
                out.append(exc)
        return out

    def encode(self, sender: int, round_: int, iteration: int, fields: Mapping) -> bytes:
        """``encode_bids`` of a message with these fields, without the generic encoder's
        per-call work."""
        parts = [self._head, self._srt.pack(sender, round_, iteration)]
        for (name, dt, count, _, _), head in zip(self.fields, self._pieces):
            if dt == _I32:
                arr = narrow(np.asarray(fields[name], dtype=np.int64))
                if arr is None:
                    raise WireError(f"field {name!r}: a value outside 32 bits")
            else:
                arr = np.asarray(fields[name], dtype=dt)
            if arr.size != count:
                raise WireError(f"field {name!r}: {arr.size} values, expected {count}")
            parts += (head, arr.tobytes())
        return b"".join(parts)

    def stack(self, frames: list[bytes]) -> Bids:
        """Frames returned by ``check`` (any senders, in the order wanted) as ``Bids``:
        float fields are read-only views into one buffer, integer fields widened to int64;
        no per-frame work."""
        rows = np.frombuffer(b"".join(frames), dtype=self._record)
        fields = {name: _as_sent(rows[name]) for name, *_ in self.fields}
        return Bids(sender=rows["sender"].astype(np.int64), round=rows["round"].astype(np.int64),
                    fields=fields)
