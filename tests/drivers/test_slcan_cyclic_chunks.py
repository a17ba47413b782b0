"""``FastSlcanBus.recv_cyclic`` decodes a whole chunk of the usual kind (replies, then the cyclic
TPDOs' lines) at once; everything else goes line by line. The chunk decoder must be invisible:
for any byte stream, cut anywhere, the slots filled, the TPDOs dropped as stale, the other frames
handed on, the reply, garbage and BELL counts and what is left buffered are those of the
line-by-line read of the same stream — and of the stream fed one byte at a time (which never
forms a whole chunk).

The port is a real pty (python-can's open writes its commands there); the reads themselves are
scripted (``_take`` replaced), so where the stream is cut is the test's choice, not the kernel's.
"""

from __future__ import annotations

import os
import random

import pytest

from drivers.can.slcan import FastSlcanBus

NODE = 5
HEADS = {b"t%03X" % (0x180 + NODE): 0, b"t%03X" % (0x280 + NODE): 1}


def _hex(rng: random.Random, n: int, lower: bool = False) -> bytes:
    h = bytes(rng.randrange(256) for _ in range(n)).hex()
    return (h if lower else h.upper()).encode()


def _line(rng: random.Random) -> bytes:
    """One line of what an adapter may send during the cyclic phase, with its terminator."""
    kind = rng.choices(
        ["z", "tpdo1", "tpdo2", "ok", "bell", "other", "lower", "badhex", "dlc", "space",
         "garbage", "Z", "long"],
        weights=[30, 20, 20, 2, 2, 4, 2, 2, 2, 1, 1, 1, 1])[0]
    if kind == "z":
        return b"z\r"
    if kind == "tpdo1":
        return b"t%03X1" % (0x180 + NODE) + _hex(rng, 1) + b"\r"
    if kind == "tpdo2":
        return b"t%03X8" % (0x280 + NODE) + _hex(rng, 8) + b"\r"
    if kind == "ok":
        return b"\r"
    if kind == "bell":
        return b"\a"
    if kind == "other":        # the node's heartbeat, an EMCY
        return rng.choice([b"t%03X105\r" % (0x700 + NODE),
                           b"t%03X8" % (0x80 + NODE) + _hex(rng, 8) + b"\r"])
    if kind == "lower":        # lower-case hex: a TPDO the heads do not match (the general way)
        return b"t%03x8" % (0x280 + NODE) + _hex(rng, 8, lower=True) + b"\r"
    if kind == "badhex":
        return b"t%03X1G0\r" % (0x180 + NODE)
    if kind == "dlc":          # shorter than its DLC says
        return b"t%03X8" % (0x280 + NODE) + _hex(rng, 7) + b"\r"
    if kind == "space":        # fromhex would skip the blank
        return b"t%03X2 A0B\r" % (0x180 + NODE)
    if kind == "garbage":
        return b"hello\r"
    if kind == "Z":
        return b"Z\r"
    return b"t" + b"1" * 200 + b"\r"          # longer than any SLCAN line


def _stream(seed: int, ticks: int) -> list[list[bytes]]:
    """Per tick, the chunks the port delivers: mostly cut at line ends (whole chunks, the decoder's
    case), sometimes anywhere."""
    rng = random.Random(seed)
    out = []
    for _ in range(ticks):
        lines = [_line(rng) for _ in range(rng.randrange(0, 7))]
        if rng.random() < 0.6:                 # the usual tick: replies, then both TPDOs
            lines = [b"z\r"] * rng.randrange(0, 3) + [
                b"t%03X1" % (0x180 + NODE) + _hex(rng, 1) + b"\r",
                b"t%03X8" % (0x280 + NODE) + _hex(rng, 8) + b"\r"]
            if rng.random() < 0.5:
                lines.reverse()
        data = b"".join(lines)
        cuts: list[int] = []
        if rng.random() < 0.7:                 # at line ends
            pos = 0
            for ln in lines:
                pos += len(ln)
                if rng.random() < 0.5:
                    cuts.append(pos)
        else:
            cuts = sorted(rng.sample(range(1, len(data)), min(3, max(0, len(data) - 1)))) \
                if len(data) > 1 else []
        bounds = [0, *cuts, len(data)]
        out.append([data[a:b] for a, b in zip(bounds, bounds[1:]) if b > a])
    return out


@pytest.fixture
def bus_factory():
    made = []

    def make() -> FastSlcanBus:
        master, slave = os.openpty()
        bus = FastSlcanBus(os.ttyname(slave), bitrate=1_000_000, sleep_after_open=0)
        made.append((bus, master, slave))
        return bus

    yield make
    for bus, master, slave in made:
        bus.shutdown()
        os.close(master)
        os.close(slave)


def _run(bus: FastSlcanBus, stream: list[list[bytes]], how: str, writes: list[int]) -> list:
    """Each tick: frames written (``unacked`` up by that many), then ``recv_cyclic`` over the
    tick's chunks (``how``: "chunks" as cut, "lines" the same chunks with the decoder off,
    "bytes" one byte per read). What a call leaves unread carries over, in order."""
    if how == "lines":
        bus._cyclic_lines = lambda rest, heads: None               # type: ignore[method-assign]
    bus.replies = bus.commands_out          # the open's replies, as if all had come
    queue: list[bytes] = []

    def take(deadline, look_first=False):
        return queue.pop(0) if queue else None

    bus._take = take                                                # type: ignore[method-assign]
    record = []
    for chunks, w in zip(stream, writes):
        if how == "bytes":
            queue.extend(bytes([b]) for c in chunks for b in c)
        else:
            queue.extend(chunks)
        bus.frames_out += w
        bus.unacked += w
        got: list[bytes | None] = [None, None]
        others: list = []
        stale = bus.recv_cyclic(HEADS, got, 0.0, others.append)
        record.append((got, stale,
                       [(m.arbitration_id, bytes(m.data), m.is_extended_id, m.is_remote_frame)
                        for m in others],
                       bus.unacked))
        if how == "bytes":                   # the same unread bytes, one per read
            rest = b"".join(queue)
            queue[:] = [rest] if rest else []
    record.append(("end", bus.replies, bus.unacked, bus.garbage, bus.nacks, list(bus._lines),
                   bytes(bus._buffer), bus._skipping))
    return record


@pytest.mark.parametrize("seed", range(40))
def test_a_chunk_decoded_whole_reads_as_its_lines_and_its_bytes(bus_factory, seed):
    stream = _stream(seed, 30)
    rng = random.Random(1000 + seed)
    writes = [rng.choice([0, 1, 1, 1, 2, 3]) for _ in stream]
    fast = _run(bus_factory(), stream, "chunks", writes)
    lines = _run(bus_factory(), stream, "lines", writes)
    assert fast == lines
    # one byte a read: no whole chunk ever; the bytes not yet read when a call returns differ in
    # where they wait (the port, not the bus's lines), so the end state is compared as a stream
    by_byte = _run(bus_factory(), stream, "bytes", writes)
    assert [r[:3] for r in fast[:-1]] == [r[:3] for r in by_byte[:-1]]
    assert fast[-1][1:5] == by_byte[-1][1:5]


def test_the_decoder_takes_the_usual_tick_whole(bus_factory):
    """The usual chunk (the SYNC's reply, then both TPDOs) fills both slots without a line of it
    going through the line-by-line read (so the test above compares two different paths)."""
    bus = bus_factory()
    bus.replies = bus.commands_out
    split = []
    bus._split = lambda data: split.append(data)                    # type: ignore[method-assign]
    chunks = [b"z\rz\r", b"z\rt1851A5\rt2858" + b"0102030405060708" + b"\r"]
    bus._take = lambda deadline, look_first=False: chunks.pop(0) if chunks else None  # type: ignore[method-assign]
    bus.frames_out += 3
    bus.unacked = 3
    got: list[bytes | None] = [None, None]
    assert bus.recv_cyclic(HEADS, got, 0.0, lambda m: None) == 0
    assert got == [b"\xa5", bytes(range(1, 9))]
    assert split == [] and bus.unacked == 0 and bus.replies == bus.commands_out + 3


def test_a_tpdo_in_a_whole_chunk_while_a_frame_waits_for_its_reply_is_stale(bus_factory):
    bus = bus_factory()
    bus.replies = bus.commands_out
    chunks = [b"z\rt1851A5\rt2858" + b"00" * 8 + b"\r", b"z\rt1851A6\rt2858" + b"11" * 8 + b"\r"]
    bus._take = lambda deadline, look_first=False: chunks.pop(0) if chunks else None  # type: ignore[method-assign]
    bus.frames_out += 2
    bus.unacked = 2                        # the first chunk's TPDOs answered the SYNC before
    got: list[bytes | None] = [None, None]
    assert bus.recv_cyclic(HEADS, got, 0.0, lambda m: None) == 2
    assert got == [b"\xa6", b"\x11" * 8]


@pytest.mark.parametrize("seed", range(10))
def test_take_lines_counts_the_z_replies_and_hands_on_every_other_line_in_order(bus_factory,
                                                                                seed):
    """With the node producing SYNC the host decodes the lines itself (take_lines); the z
    replies are counted by the bus as parse_line would count them, and left out."""
    stream = [c for tick in _stream(seed, 20) for c in tick]
    bus, ref = bus_factory(), bus_factory()
    for b in (bus, ref):
        b.replies = b.commands_out
        b.frames_out += 500
        b.unacked = 500
    chunks = list(stream)
    bus._take = lambda deadline, look_first=False: chunks.pop(0) if chunks else None  # type: ignore[method-assign]
    got: list[bytes] = []
    while chunks:
        got += bus.take_lines(0.0)
    # the reference: the same bytes split into lines, every z through parse_line
    ref._split(b"".join(stream))
    want = [ln for ln in ref._lines if ln != b"z"]
    for ln in list(ref._lines):
        if ln == b"z":
            assert ref.parse_line(ln) is None
    assert got == want
    assert (bus.replies, bus.unacked) == (ref.replies, ref.unacked)
    assert bus.replies > bus.commands_out or b"z\r" not in b"".join(stream)
