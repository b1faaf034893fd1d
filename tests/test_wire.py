"""The emulator's wire format: exact round trips and rejection of bad frames."""

import struct

import numpy as np
import pytest

from swarm import wire
from swarm.algorithms.protocol import MESSAGE_VERSION, NO_ROBOT

SCHEMA = {"y": (np.float64, (5,)), "z": (np.int64, (5,))}
Y = [1.5, float("inf"), -float("inf"), -0.0, 5e-324]
Z = [0, NO_ROBOT, 3, -1, 2 ** 31 - 2]      # the ends of what an integer field may hold


def message(run="run-1", alg="acalm", sender=3, rnd=7, y=Y, z=Z):
    return {"v": MESSAGE_VERSION, "alg": alg, "run": run, "sender": sender, "round": rnd,
            "fields": {"y": list(y), "z": list(z)}}


def decode(buf, sender=3, run="run-1", alg="acalm", schema=SCHEMA):
    return wire.decode_bids(buf, run=run, alg=alg, sender=sender, schema=schema)


def fast(sender=3, run="run-1", alg="acalm", schema=SCHEMA):
    layout = wire.BidLayout(run=run, alg=alg, schema=schema)
    return lambda buf: layout.decode(buf, sender)


@pytest.mark.parametrize("dec", ["generic", "fast"])
def test_bids_round_trip_bit_exact(dec, rng):
    y = np.concatenate([rng.normal(size=2) * 1e300, [np.inf, -np.inf, np.nan]])
    m = message(y=y.tolist())
    buf = wire.encode_bids(m, iteration=11)
    f = decode(buf) if dec == "generic" else fast()(buf)
    assert (f.sender, f.round, f.iteration, f.run, f.alg, f.version) == (3, 7, 11, "run-1", "acalm", MESSAGE_VERSION)
    assert f.arrays["y"].dtype == np.float64 and f.arrays["z"].dtype == np.int64
    assert f.arrays["y"].tobytes() == np.asarray(y, dtype="<f8").tobytes()      # bit for bit
    assert f.arrays["z"].tolist() == Z
    out = f.message()
    assert out["sender"] == 3 and out["round"] == 7 and out["v"] == MESSAGE_VERSION


def test_special_values_survive():
    f = decode(wire.encode_bids(message(), 0))
    y = f.arrays["y"]
    assert y[1] == np.inf and y[2] == -np.inf and np.signbit(y[3]) and y[4] == 5e-324
    assert int(f.arrays["z"][1]) == NO_ROBOT


@pytest.mark.parametrize("dec", ["generic", "fast"])
def test_integer_fields_travel_in_32_bits_and_reject_what_does_not_fit(dec):
    """Winners and epochs travel as int32 ('l'), ``NO_ROBOT`` as the int32 maximum; a bid
    field outside 32 bits (sent as 'q' by the generic encoder) is refused by both
    decoders, and the layout cannot encode one."""
    buf = wire.encode_bids(message(), 0)
    assert len(buf) == len(wire.encode_bids(message(z=[0] * 5), 0))
    assert buf.count(b"zl") == 1
    for big in (2 ** 31 - 1, -2 ** 31 - 1, 2 ** 62):
        frame = wire.encode_bids(message(z=Z[:4] + [big]), 0)
        with pytest.raises(wire.WireError, match="field 'z': a value outside 32 bits"):
            decode(frame) if dec == "generic" else fast()(frame)
    with pytest.raises(wire.WireError, match="outside 32 bits"):
        wire.BidLayout(run="run-1", alg="acalm", schema=SCHEMA).encode(3, 0, 0, {"y": Y, "z": Z[:4] + [2 ** 40]})


def test_other_integer_arrays_keep_all_64_bits():
    """State frames' arrays (a digest, counters) go as int64 where they do not fit."""
    counters = {"cpu_ms": 2 ** 40, "pid": 7}
    f = wire.decode_state(wire.encode_state(run="r", alg="acalm", sender=0, iteration=1, round=1,
                                            path=(3, 1), counters=counters, ckey=b"key"), run="r")
    assert f.counters()["cpu_ms"] == 2 ** 40 and f.counters()["pid"] == 7 and f.path() == (3, 1)
    assert f.ckey() == wire.digest(b"key")


def test_fast_and_generic_decoders_agree_on_other_field_order():
    buf = wire.encode(wire.KIND_BIDS, run="run-1", alg="acalm", sender=3, round=1, iteration=2,
                      arrays={"z": Z, "y": Y})      # not the template's order: slow path
    a, b = decode(buf), fast()(buf)
    assert a.arrays["y"].tobytes() == b.arrays["y"].tobytes()
    assert a.arrays["z"].tolist() == b.arrays["z"].tolist()


def test_layout_encode_equals_the_generic_encoder():
    layout = wire.BidLayout(run="run-1", alg="acalm", schema=SCHEMA)
    m = message()
    assert layout.encode(3, 7, 11, m["fields"]) == wire.encode_bids(m, iteration=11)
    with pytest.raises(wire.WireError, match="expected 5"):
        layout.encode(3, 7, 11, {"y": Y[:4], "z": Z})


def test_checked_frames_stack_into_bids():
    """What a robot feeds its consensus: frames checked one by one, stacked at once; a
    frame in another field order comes back in the layout's own."""
    layout = wire.BidLayout(run="run-1", alg="acalm", schema=SCHEMA)
    a = wire.encode_bids(message(sender=3, rnd=7), iteration=2)
    b = wire.encode(wire.KIND_BIDS, run="run-1", alg="acalm", sender=5, round=9, iteration=2,
                    arrays={"z": Z[::-1], "y": Y[::-1]})
    checked = [layout.check(a, 3), layout.check(b, 5)]
    assert [(r, it) for r, it, _ in checked] == [(7, 2), (9, 2)]
    bids = layout.stack([f for _, _, f in checked])
    assert bids.sender.tolist() == [3, 5] and bids.round.tolist() == [7, 9]
    assert bids.fields["y"].tobytes() == np.asarray([Y, Y[::-1]], dtype="<f8").tobytes()
    assert bids.fields["z"].tolist() == [Z, Z[::-1]]
    with pytest.raises(wire.WireError, match="sender 3 does not match"):
        layout.check(a, 4)
    assert len(layout.stack([])) == 0


def _bad_frames():
    """(name, frame, what the error must say): each frame is rejected for its own reason."""
    good = wire.encode_bids(message(), 0)
    yield "empty", b"", "truncated frame"
    yield "truncated", good[:-1], "truncated data"
    yield "trailing", good + b"\x00", "trailing bytes"
    yield "garbage", b"hello, robots" * 10, "bad magic"
    yield "bad magic", b"XXXX" + good[4:], "bad magic"
    yield "wire version", good[:4] + bytes([wire.WIRE_VERSION + 1]) + good[5:], "wire version"
    yield "message version", good[:5] + bytes([MESSAGE_VERSION + 1]) + good[6:], "message version"
    yield "kind", good[:6] + bytes([wire.KIND_STATE]) + good[7:], "kind"
    yield "foreign run", wire.encode_bids(message(run="other-run"), 0), "foreign run"
    yield "wrong algorithm", wire.encode_bids(message(alg="cbaa"), 0), "algorithm 'cbaa'"
    yield "wrong sender", wire.encode_bids(message(sender=4), 0), "sender 4"
    yield "wrong shape", wire.encode_bids(message(y=Y[:4], z=Z[:4]), 0), r"float64\(4,\), expected float64\(5,\)"
    yield "missing field", wire.encode(wire.KIND_BIDS, run="run-1", alg="acalm", sender=3, round=0,
                                       iteration=0, arrays={"y": Y}), r"fields \['y'\], expected"
    yield "extra field", wire.encode(wire.KIND_BIDS, run="run-1", alg="acalm", sender=3, round=0,
                                     iteration=0, arrays={"y": Y, "z": Z, "w": Y}), r"fields \['w', 'y', 'z'\]"
    yield "wrong dtype", wire.encode(wire.KIND_BIDS, run="run-1", alg="acalm", sender=3, round=0,
                                     iteration=0, arrays={"y": Z, "z": Z}), r"int64\(5,\), expected float64"
    huge = struct.pack("<B1sBBI", 1, b"y", ord("d"), 1, 2 ** 31)
    yield "lying shape", good[:24] + bytes([5, 5, 1, 0]) + b"run-1acalm" + huge, "array 'y': truncated"


@pytest.mark.parametrize("name,buf,why", list(_bad_frames()), ids=[n for n, _, _ in _bad_frames()])
@pytest.mark.parametrize("dec", ["generic", "fast"])
def test_rejects_bad_frames(name, buf, why, dec):
    with pytest.raises(wire.WireError, match=why):
        decode(buf) if dec == "generic" else fast()(buf)


def test_rejects_oversized():
    buf = wire.encode_bids(message(), 0)
    with pytest.raises(wire.WireError, match="oversized"):
        wire.decode_bids(buf, run="run-1", alg="acalm", sender=3, schema=SCHEMA, max_bytes=len(buf) - 1)


def test_random_bytes_never_crash(rng):
    good = wire.encode_bids(message(), 0)
    dec = fast()
    accepted = rejected = 0
    for _ in range(2000):
        b = bytearray(good)
        for _ in range(int(rng.integers(1, 4))):
            b[int(rng.integers(len(b)))] = int(rng.integers(256))
        try:
            f = dec(bytes(b))
        except wire.WireError:
            rejected += 1
            continue
        # accepted: then it is a structurally valid frame from sender 3
        assert f.sender == 3 and f.arrays["y"].shape == (5,)
        accepted += 1
    assert accepted > 0 and rejected > 0          # both branches were exercised


def test_state_round_trip():
    counters = {k: i * 10 for i, k in enumerate(wire.STATE_COUNTERS)}
    buf = wire.encode_state(run="r", alg="cbba", sender=5, iteration=9, round=9, path=(4, 1, 7),
                            counters=counters, y=[np.inf, 2.0], ckey=b"key", final=True)
    f = wire.decode_state(buf, run="r", sender=5)
    assert f.path() == (4, 1, 7) and f.final and f.iteration == 9
    assert f.counters() == counters
    assert f.ckey() == wire.digest(b"key")
    assert f.arrays["y"][0] == np.inf
    with pytest.raises(wire.WireError, match="foreign run"):
        wire.decode_state(buf, run="other", sender=5)
    with pytest.raises(wire.WireError, match="sender 5"):
        wire.decode_state(buf, run="r", sender=6)
    with pytest.raises(wire.WireError, match="kind"):
        wire.decode_state(wire.encode_bids(message(run="r"), 0), run="r")


def test_idle_path_and_compactness():
    buf = wire.encode_state(run="r", alg="acalm", sender=0, iteration=1, round=1, path=(),
                            counters={})
    assert wire.decode_state(buf, run="r").path() == ()
    m = message(y=[0.5] * 120, z=list(range(120)))
    assert len(wire.encode_bids(m, 0)) < (8 + 4) * 120 + 64


def test_checking_many_frames_at_once_agrees_with_checking_each(rng):
    """``check_many`` (one numpy comparison for frames in the layout) accepts and rejects
    exactly what ``check`` does, with the same results and errors: mutated frames of the
    right size (the batch path), every bad frame, another field order, wrong senders."""
    layout = wire.BidLayout(run="run-1", alg="acalm", schema=SCHEMA)
    good = wire.encode_bids(message(), 0)
    frames, senders = [], []
    for i in range(300):
        b = bytearray(good)
        if i % 3:
            for _ in range(int(rng.integers(1, 3))):
                b[int(rng.integers(len(b)))] = int(rng.integers(256))
        frames.append(bytes(b))
        senders.append(3 if i % 7 else 4)
    for _, buf, _ in _bad_frames():
        frames.append(buf)
        senders.append(3)
    frames.append(wire.encode(wire.KIND_BIDS, run="run-1", alg="acalm", sender=3, round=1,
                              iteration=2, arrays={"z": Z, "y": Y}))
    senders.append(3)

    def one(buf, sender):
        try:
            return layout.check(buf, sender)
        except wire.WireError as exc:
            return str(exc)

    def shown(got):
        return str(got) if isinstance(got, wire.WireError) else got

    for batch in (frames, frames[:300]):        # mixed sizes, and all of one size
        together = [shown(g) for g in layout.check_many(batch, senders[:len(batch)])]
        assert together == [one(b, s) for b, s in zip(batch, senders)]
    kinds = {type(g) for g in layout.check_many(frames[:300], senders[:300])}
    assert kinds == {tuple, wire.WireError}         # both outcomes were exercised
