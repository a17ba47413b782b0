"""The serial wire protocol (drivers.serial.frames) against independent truth.

The CRC is checked against a bitwise CRC-16/XMODEM written here from its definition (not
``binascii``), frames against a layout packed here by hand, and the parser against streams whose
content (good frames, garbage runs and their lengths) the test knows in advance.
"""

from __future__ import annotations

import math
import random
import struct

import numpy as np
import pytest

from drivers.serial import frames as F
from drivers.serial.frames import DeviceInfo, FrameError, FrameParser

# ---- independent truth ---------------------------------------------------------------------

def crc16_xmodem(data: bytes) -> int:
    """CRC-16/XMODEM from its definition: poly 0x1021, init 0, no reflection, no final xor."""
    crc = 0
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def bits(x: float) -> bytes:
    return struct.pack("<d", x)


def drain(parser: FrameParser,
          limit: int = 10_000) -> tuple[list[tuple[int, bytes]], list[FrameError]]:
    """Call ``next()`` until it returns None; collect frames and FrameErrors in order."""
    got: list[tuple[int, bytes]] = []
    errs: list[FrameError] = []
    for _ in range(limit):
        try:
            fr = parser.next()
        except FrameError as e:
            errs.append(e)
            continue
        if fr is None:
            return got, errs
        got.append(fr)
    raise AssertionError("parser never returned None")


def parse_one(data: bytes) -> tuple[int, bytes]:
    p = FrameParser()
    p.feed(data)
    got, errs = drain(p)
    assert errs == [] and len(got) == 1, (got, errs)
    assert p.buffered == 0
    return got[0]


AWKWARD = [0.0, -0.0, 0.1, -1.0 / 3.0, math.pi, 5e-324, -2.2250738585072014e-308,
           1.7976931348623157e308, math.nextafter(10.0, 0.0), 1e-300]


# ---- CRC -----------------------------------------------------------------------------------

def test_reference_crc_check_value():
    assert crc16_xmodem(b"123456789") == 0x31C3
    assert F._crc(b"123456789", 0) == 0x31C3


@pytest.mark.parametrize("kind,payload", [
    (F.START, b""),
    (F.HELLO, b"\x01\x00"),
    (F.SAMPLE, bytes(range(18)) + bytes(16)),
    (F.INFO, bytes(range(255))),
])
def test_frame_layout_and_crc_match_independent_crc(kind, payload):
    fr = F.frame(kind, payload)
    body = bytes((kind, len(payload))) + payload
    assert fr == b"\xa5\x5a" + body + struct.pack("<H", crc16_xmodem(body))


def test_crc_random_payloads_match_independent_crc():
    rng = random.Random(1234)
    for _ in range(200):
        payload = bytes(rng.randrange(256) for _ in range(rng.randrange(256)))
        fr = F.frame(F.INFO, payload)
        assert struct.unpack("<H", fr[-2:])[0] == crc16_xmodem(fr[2:-2])


def test_payload_longer_than_255_is_refused():
    F.frame(F.INFO, bytes(255))
    with pytest.raises(ValueError, match="256 bytes"):
        F.frame(F.INFO, bytes(256))


# ---- round trips -----------------------------------------------------------------------------

def test_hello_round_trip():
    for v in (0, 1, 0x1234, 0xFFFF):
        kind, payload = parse_one(F.hello(v))
        assert kind == F.HELLO and F.parse_hello(payload) == v
    kind, payload = parse_one(F.hello())
    assert F.parse_hello(payload) == F.VERSION == 2


@pytest.mark.parametrize("kind", [F.START, F.STOP])
def test_empty_frames_round_trip(kind):
    fr = F.frame(kind)
    assert len(fr) == F.OVERHEAD
    assert parse_one(fr) == (kind, b"")


@pytest.mark.parametrize("name, rig", [("", ""), ("labrig µC", "solar-panel"),
                                       ("Prüfstand ✓ 梁 🛠", "Stahl ✓"), ("x" * 200, "steel-beam")])
@pytest.mark.parametrize("emulated", [False, True])
def test_info_round_trip(name, rig, emulated):
    d = DeviceInfo(version=0xBEEF, n_ai=255, n_ao=3, n_do=17, sample_rate_hz=1000.0 / 3.0,
                   watchdog_s=0.1, device_now=123456.789012345, name=name, rig=rig,
                   emulated=emulated)
    kind, payload = parse_one(F.info(d))
    assert kind == F.INFO
    got = F.parse_info(payload)
    assert got == d
    assert bits(got.sample_rate_hz) == bits(d.sample_rate_hz)
    assert bits(got.device_now) == bits(d.device_now)
    # The layout of version 2, packed by hand: 31 fixed bytes, the rig's name, the device's name.
    r = rig.encode("utf-8")
    head = (struct.pack("<HBBBB", 0xBEEF, 255, 3, 17, 1 if emulated else 0)
            + bits(1000.0 / 3.0) + bits(0.1) + bits(123456.789012345) + bytes((len(r),)))
    assert payload == head + r + name.encode("utf-8")


def test_a_version_1_info_parses_for_its_refusal():
    # The old layout (29 fixed bytes, no flags, no rig): what a host needs to name it and refuse it.
    payload = (struct.pack("<HBBB", 1, 2, 2, 8) + bits(1000.0) + bits(0.1) + bits(5.0)
               + "old µC".encode())
    got = F.parse_info(payload)
    assert (got.version, got.n_ai, got.name, got.rig, got.emulated) == (1, 2, "old µC", "", False)
    assert F.info(got)[4:-2] == payload


@pytest.mark.parametrize("payload, why", [
    # no rig length
    (struct.pack("<HBBBB", 2, 2, 2, 8, 0) + bits(1e3) + bits(0.1) + bits(0.0), "payload"),
    (struct.pack("<HBBBB", 2, 2, 2, 8, 0) + bits(1e3) + bits(0.1) + bits(0.0) + b"\x09abc",
     "rig name is 9"),
])
def test_a_version_2_info_that_is_too_short_is_refused(payload, why):
    with pytest.raises(ValueError, match=why):
        F.parse_info(payload)


def test_info_long_names_are_cut_to_fit_one_frame():
    d = DeviceInfo(2, 2, 2, 8, 1000.0, 0.1, 0.0, "n" * 400, rig="r" * 20)
    fr = F.info(d)
    assert len(fr) == F.OVERHEAD + F.MAX_PAYLOAD
    got = F.parse_info(parse_one(fr)[1])
    assert got.rig == "r" * 20 and got.name == "n" * (F.MAX_PAYLOAD - 31 - 20)
    # A rig name that alone would not fit is cut first to what the frame holds, at a character
    # boundary.
    got = F.parse_info(parse_one(F.info(DeviceInfo(2, 2, 2, 8, 1e3, 0.1, 0.0, "dev",
                                                   rig="梁" * 100)))[1])
    n = (F.MAX_PAYLOAD - 31) // 3          # 74 three-byte characters, 2 bytes left for the name
    assert got.rig == "梁" * n and got.name == "dev"[:F.MAX_PAYLOAD - 31 - 3 * n]


@pytest.mark.parametrize("op", F.FIXTURE_OPS)
@pytest.mark.parametrize("value, direction",
                         [(0.0, 0), (-0.123456789, -1), (5e-324, 1), (1e300, 0)])
def test_fixture_round_trip_and_layout(op, value, direction):
    fr = F.fixture(op, value, direction)
    kind, payload = parse_one(fr)
    assert kind == F.FIXTURE and payload == (struct.pack("<Bb", F.FIXTURE_OPS.index(op), direction)
                                             + bits(value))
    got = F.parse_fixture(payload)
    assert got[0] == op and bits(got[1]) == bits(value) and got[2] == direction
    assert fr[2] == 0x05 and F.FIXTURE_OPS[:5] == ("release", "rest", "angle", "load", "deflection")


def test_fixture_with_an_unknown_op_or_length_is_refused():
    with pytest.raises(ValueError, match="unknown FIXTURE op 9"):
        F.parse_fixture(struct.pack("<Bb", 9, 0) + bits(0.0))
    with pytest.raises(ValueError):
        F.fixture("clamp", 1.0)
    p = FrameParser()
    p.feed(F.frame(F.FIXTURE, b"\x01\x00"))      # 2 bytes, not 10
    with pytest.raises(FrameError, match="FIXTURE frame with a 2-byte payload"):
        p.next()


@pytest.mark.parametrize("result, why",
                         [(0, ""), (1, "sim fixture: angle must be a finite number, got nan")])
def test_ack_round_trip_and_layout(result, why):
    kind, payload = parse_one(F.ack(F.FIXTURE, result, 0x1_0000_0007, why))     # seq wraps at 2**32
    assert kind == F.ACK and payload == struct.pack("<BBI", 0x05, result, 7) + why.encode()
    assert F.parse_ack(payload) == (F.FIXTURE, result, 7, why)


@pytest.mark.parametrize("ao", [[], [0.0], AWKWARD[:3], AWKWARD])
@pytest.mark.parametrize("do", [0, 1, 0xA5A5A5A5, 0xFFFFFFFF])
def test_command_round_trip(ao, do):
    fr = F.command(ao, do)
    kind, payload = parse_one(fr)
    assert kind == F.CMD
    assert payload == struct.pack(f"<I{len(ao)}d", do, *ao)     # the layout, packed by hand
    volts, got_do = F.parse_command(payload)
    assert got_do == do
    assert [bits(v) for v in volts] == [bits(v) for v in ao]


def test_command_takes_numpy_arrays():
    ao = np.array([1.5, -2.25])
    volts, do = F.parse_command(parse_one(F.command(ao, 3))[1])
    assert volts == [1.5, -2.25] and do == 3


@pytest.mark.parametrize("ai", [[], [0.25], AWKWARD])
def test_sample_round_trip(ai):
    seq, t, status, di = 0xDEADBEEF, 98765.43210987654, 0x0104, 0x8000_0001
    fr = F.sample(seq, t, status, di, ai)
    kind, payload = parse_one(fr)
    assert kind == F.SAMPLE
    assert payload == struct.pack(f"<IdHI{len(ai)}d", seq, t, status, di, *ai)
    g_seq, g_t, g_status, g_di, g_ai = F.parse_sample(payload)
    assert (g_seq, g_status, g_di) == (seq, status, di)
    assert bits(g_t) == bits(t)
    assert [bits(v) for v in g_ai] == [bits(v) for v in ai]


def test_sample_seq_is_masked_to_32_bits():
    for seq, raw in ((2**32, 0), (2**32 + 5, 5), (2**33 - 1, 0xFFFFFFFF), (-1, 0xFFFFFFFF),
                     (0xFFFFFFFF, 0xFFFFFFFF)):
        assert F.parse_sample(parse_one(F.sample(seq, 1.0, 0, 0, [0.0]))[1])[0] == raw


# ---- corruption --------------------------------------------------------------------------------

def clean_sample(n_ai: int = 2) -> bytes:
    """A SAMPLE frame with no 0xA5 or 0x5A byte after its sync: a single bit flip then cannot
    create a second sync inside it, so exactly what must happen to it is known."""
    for seq in range(1000):
        fr = F.sample(seq, 12.5 + seq / 1000.0, 0, 0b1011, [0.5 * (k + 1) for k in range(n_ai)])
        if 0xA5 not in fr[2:] and 0x5A not in fr[2:]:
            return fr
    raise AssertionError("no clean sample frame found")


def good_samples(n: int, start: int = 100, n_ai: int = 2) -> list[bytes]:
    return [F.sample(start + k, 1.0 + k * 1e-3, 0, k, [0.1 * k] * n_ai) for k in range(n)]


def test_every_single_bit_flip_of_a_sample_is_detected():
    good = clean_sample()
    for i in range(len(good)):
        for b in range(8):
            bad = bytearray(good)
            bad[i] ^= 1 << b
            p = FrameParser()
            p.feed(bytes(bad))
            got, _ = drain(p)
            assert got == [], f"flip of byte {i} bit {b} produced a frame {got}"


def test_every_single_bit_flip_is_discarded_and_the_next_frames_survive():
    """With good frames behind it, each corrupted frame is one FrameError of exactly its own
    bytes, and every good frame after it comes out (even when the flip made the length longer,
    swallowing the following frames until the CRC fails and the parser rescans)."""
    good = clean_sample()
    after = good_samples(8)                  # > 255 bytes: enough to finish the longest length
    expected = [F.parse_sample(fr[4:-2]) for fr in after]
    for i in range(len(good)):
        for b in range(8):
            bad = bytearray(good)
            bad[i] ^= 1 << b
            p = FrameParser()
            p.feed(bytes(bad) + b"".join(after))
            got, errs = drain(p)
            where = f"flip of byte {i} bit {b}"
            assert [F.parse_sample(pl) for _, pl in got] == expected, where
            assert len(errs) == 1, (where, errs)
            assert errs[0].data == bytes(bad), where
            assert (p.errors, p.discarded, p.frames) == (1, len(good), len(after)), where
            assert p.buffered == 0


# ---- chunking ---------------------------------------------------------------------------------

def test_random_chunking_yields_every_frame_in_order():
    rng = np.random.default_rng(20240607)
    msgs = []
    for k in range(300):
        kind = int(rng.integers(4))
        if kind == 0:
            msgs.append(F.sample(k, k * 1e-3, k % 3, k * 7,
                                 rng.normal(size=int(rng.integers(0, 30))).tolist()))
        elif kind == 1:
            msgs.append(F.command(rng.normal(size=int(rng.integers(0, 31))).tolist(),
                                  int(rng.integers(2**32))))
        elif kind == 2:
            msgs.append(F.info(DeviceInfo(1, k % 256, 2, 8, 1000.0, 0.1, float(k), f"dev {k}")))
        else:
            msgs.append(F.frame(F.START if k % 2 else F.STOP))
    stream = b"".join(msgs)
    p = FrameParser()
    got = []
    pos = 0
    while pos < len(stream):
        n = int(rng.integers(1, 64))
        p.feed(stream[pos:pos + n])
        pos += n
        g, errs = drain(p)
        assert errs == []
        got += g
    assert [F.frame(kind, payload) for kind, payload in got] == msgs
    assert (p.frames, p.errors, p.discarded, p.buffered) == (len(msgs), 0, 0, 0)


def test_byte_by_byte_partial_frame_returns_none_until_complete():
    fr = F.sample(7, 0.5, 0, 1, [1.0, 2.0])
    p = FrameParser()
    for k, byte in enumerate(fr[:-1]):
        p.feed(bytes((byte,)))
        assert p.next() is None, k
        assert p.buffered == k + 1
    p.feed(fr[-1:])
    assert p.next() == (F.SAMPLE, fr[4:-2])
    assert p.next() is None
    assert (p.frames, p.errors, p.discarded) == (1, 0, 0)


def test_header_only_waits_for_the_payload():
    fr = F.info(DeviceInfo(1, 2, 2, 8, 1000.0, 0.1, 3.0, "dev"))
    p = FrameParser()
    p.feed(fr[:4])
    assert p.next() is None
    p.feed(fr[4:-1])
    assert p.next() is None
    p.feed(fr[-1:])
    assert p.next() == (F.INFO, fr[4:-2])


def test_trailing_a5_is_kept_as_half_a_sync():
    good = F.frame(F.START)
    p = FrameParser()
    p.feed(b"\x00\x01\x02\xa5")
    with pytest.raises(FrameError, match="no frame sync") as ei:
        p.next()
    assert ei.value.data == b"\x00\x01\x02"           # the 0xA5 is not among the discarded
    assert p.buffered == 1 and p.discarded == 3
    assert p.next() is None
    p.feed(good[1:])                                  # the rest of the frame: 5A ...
    assert p.next() == (F.START, b"")
    assert (p.errors, p.discarded, p.frames) == (1, 3, 1)


def test_lone_a5_alone_is_not_an_error_yet():
    p = FrameParser()
    p.feed(b"\xa5")
    assert p.next() is None
    assert (p.errors, p.discarded, p.buffered) == (0, 0, 1)


def test_no_sync_garbage_is_reported_once_per_feed_and_nothing_kept():
    p = FrameParser()
    p.feed(b"hello world\r\n")
    with pytest.raises(FrameError) as ei:
        p.next()
    assert ei.value.data == b"hello world\r\n"
    assert p.next() is None and p.buffered == 0


# ---- garbage between good frames: one FrameError per run, resync, counters --------------------

TRUNCATED = F.sample(55, 2.0, 0, 0, [3.0, 4.0])[:20]


def random_garbage(n: int, seed: int) -> bytes:
    """Random bytes without 0xA5 (so no accidental sync: one run of garbage, one error)."""
    rng = np.random.default_rng(seed)
    g = rng.integers(0, 256, size=n, dtype=np.uint8)
    g[g == 0xA5] = 0x00
    return g.tobytes()


GARBAGE = {
    # name: (bytes, what the message must say)
    "random": (random_garbage(57, 1), "no frame sync"),
    "lone a5": (b"\xa5", "no frame sync"),
    "a5 a5": (b"\xa5\xa5", "no frame sync"),
    "text": (b"AT+RESET\r\n", "no frame sync"),
    "unknown type": (b"\xa5\x5a\x7e\x00\x11\x22", "unknown frame type 0x7e"),
    "unknown type, no payload": (b"\xa5\x5a\x00\x02", "unknown frame type 0x00"),
    "START with payload": (b"\xa5\x5a\x02\x05\x01\x02\x03", "START frame with a 5-byte payload"),
    "HELLO too long": (b"\xa5\x5a\x01\x03\x01\x00\x00", "HELLO frame with a 3-byte payload"),
    "SAMPLE too short": (b"\xa5\x5a\x82\x11" + bytes(17), "SAMPLE frame with a 17-byte payload"),
    "SAMPLE odd length": (b"\xa5\x5a\x82\x13" + bytes(19), "SAMPLE frame with a 19-byte payload"),
    "INFO too short": (b"\xa5\x5a\x81\x1c" + bytes(28), "INFO frame with a 28-byte payload"),
    "CMD odd length": (b"\xa5\x5a\x03\x05" + bytes(5), "CMD frame with a 5-byte payload"),
    "bad CRC": (F.frame(F.START)[:-1] + bytes([F.frame(F.START)[-1] ^ 0x01]),
                "START frame with a bad CRC"),
    "truncated SAMPLE": (TRUNCATED, "SAMPLE frame with a bad CRC"),
}


@pytest.mark.parametrize("name", list(GARBAGE))
def test_garbage_between_good_frames(name):
    garbage, why = GARBAGE[name]
    before, after = good_samples(3, start=0), good_samples(9, start=3)
    p = FrameParser()
    p.feed(b"".join(before) + garbage + b"".join(after))
    got, errs = drain(p)
    assert [F.frame(k, pl) for k, pl in got] == before + after
    assert len(errs) == 1, errs
    err = errs[0]
    assert err.data == garbage
    assert err.why == why
    msg = str(err)
    assert why in msg
    assert garbage[:16].hex(" ") in msg                     # shows the bytes
    assert f"{len(garbage)} byte" in msg
    assert ("…" in msg) == (len(garbage) > 16)
    assert "\n" not in msg
    assert (p.errors, p.discarded, p.frames, p.buffered) == (1, len(garbage), 12, 0)


def test_truncated_frame_longer_than_what_follows_waits_then_resyncs():
    """A truncated frame whose declared length runs past the next (short) good frame holds that
    frame back until enough bytes have come to check its CRC; then both good frames come out."""
    start = F.frame(F.START)
    p = FrameParser()
    p.feed(TRUNCATED[:8] + start)
    assert drain(p) == ([], [])                 # can't tell yet: the SAMPLE claims 34 bytes
    p.feed(b"".join(good_samples(1)))
    got, errs = drain(p)
    assert [F.frame(k, pl) for k, pl in got] == [start] + good_samples(1)
    assert len(errs) == 1 and errs[0].data == TRUNCATED[:8]
    assert "bad CRC" in str(errs[0])


def test_many_garbage_runs_in_one_stream_randomly_chunked():
    rng = random.Random(99)
    pieces: list[tuple[str, bytes]] = []
    n_good = 0
    garbage_bytes = 0
    runs = 0
    names = list(GARBAGE)
    for k in range(200):
        pieces.append(("good", F.sample(k, k * 1e-3, 0, k, [k * 0.5, -k * 0.25])))
        n_good += 1
        if rng.random() < 0.3:
            g = GARBAGE[rng.choice(names)][0]
            pieces.append(("bad", g))
            garbage_bytes += len(g)
            runs += 1
    for fr in good_samples(2, start=1000):    # end on good frames: no garbage left pending
        pieces.append(("good", fr))
        n_good += 1
    stream = b"".join(b for _, b in pieces)
    p = FrameParser()
    got: list[tuple[int, bytes]] = []
    errs: list[FrameError] = []
    # A run split between two feeds is reported once per feed (the parser cannot know the bytes
    # still to come continue it), so errors >= runs; the discarded bytes are exactly the garbage.
    pos = 0
    while pos < len(stream):
        n = rng.randrange(120, 400)
        p.feed(stream[pos:pos + n])
        pos += n
        g, e = drain(p)
        got += g
        errs += e
    expected = [b for kind, b in pieces if kind == "good"]
    assert [F.frame(k, pl) for k, pl in got] == expected
    assert b"".join(e.data for e in errs) == b"".join(b for kind, b in pieces if kind == "bad")
    assert p.errors == len(errs)
    assert p.discarded == garbage_bytes
    assert p.frames == n_good
    assert runs >= 30 and p.errors >= runs      # a run split across feeds may report twice


def test_error_message_truncates_long_data_but_keeps_all_bytes():
    e = FrameError("no frame sync", bytes(range(40)))
    assert str(e) == ("no frame sync (40 bytes discarded: "
                      + bytes(range(16)).hex(" ") + " …)")
    assert e.data == bytes(range(40)) and e.why == "no frame sync"
    assert str(FrameError("x", b"\x01")) == "x (1 byte discarded: 01)"
    assert isinstance(e, ValueError)


def test_feed_compaction_does_not_lose_bytes():
    """Interleave feeds and reads over many frames so the internal buffer compacts often."""
    msgs = good_samples(500)
    p = FrameParser()
    got = []
    for fr in msgs:
        p.feed(fr[:10])
        got += drain(p)[0]
        p.feed(fr[10:])
        got += drain(p)[0]
    assert [F.frame(k, pl) for k, pl in got] == msgs
    assert p.buffered == 0
