"""The wire as hostile input: any bytes, in any chunking, are whole valid frames or FrameError
(never another exception); a valid frame inside garbage is found; SerialDAQ against a device that
sends garbage sees LinkProtocol, ReadTimeout or Disconnected and leaves 0 V at the device.

A small deterministic hypothesis budget (tests/drivers/fuzz_wire.py holds the harnesses; the
large budget is benchmarks/fuzz_records.py)."""

from __future__ import annotations

import struct

from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from drivers.serial import frames as F

import fuzz_wire as fw

SUITE = settings(max_examples=200, derandomize=True, database=None, deadline=None,
                 suppress_health_check=[HealthCheck.too_slow])


@SUITE
@given(data=st.binary(max_size=600), cut_at=fw.cuts)
@example(data=b"\xa5", cut_at=[])
@example(data=b"\xa5\x5a\x82\xff" + bytes(300), cut_at=[2, 3])
def test_any_bytes_in_any_chunking_are_valid_frames_or_frame_errors(data, cut_at):
    fw.check_parser(data, cut_at)


@SUITE
@given(data=fw.garbage(), cut_at=fw.cuts)
def test_wire_like_garbage_in_any_chunking_is_valid_frames_or_frame_errors(data, cut_at):
    fw.check_parser(data, cut_at)


@SUITE
@given(frames=st.lists(fw.valid_frames(), min_size=1, max_size=6), cut_at=fw.cuts)
def test_valid_frames_in_any_chunking_come_out_whole_and_alone(frames, cut_at):
    got, errors, parser = fw.parse(fw._chunks(b"".join(frames), cut_at))
    assert not errors and parser.buffered == 0
    assert [fw.wire_frame(k, p) for k, p in got] == frames


@SUITE
@given(before=fw.garbage(), frame=fw.valid_frames(), after=fw.garbage(), cut_at=fw.cuts)
@example(before=b"\xa5\x5a\x82\xf2", frame=fw.wire_frame(0x02, b""), after=b"", cut_at=[])
def test_a_valid_frame_embedded_in_garbage_is_found(before, frame, after, cut_at):
    fw.check_embedded(before, frame, after, cut_at)


@settings(SUITE, max_examples=25)
@given(garbage=fw.garbage(max_parts=6), when=fw.when_, valid_before=fw.valid_before_)
@example(garbage=b"", when="info", valid_before=0)
@example(garbage=b"\x00" * 40, when="stream", valid_before=2)
def test_serial_daq_against_a_device_sending_garbage_faults_cleanly_with_0v_written(
        garbage, when, valid_before):
    fw.check_serial(garbage, when, valid_before)


def test_a_device_whose_name_holds_a_newline_is_still_refused_in_one_line():
    # Found by the serial fuzzer: the device's name from its INFO went into the message unescaped.
    # version 0
    payload = struct.pack("<HBBBBdddB", 0, 2, 2, 8, 0, 1000.0, 0.1, 0.0, 0) + b"evil\ndevice"
    fw.check_serial(F.frame(F.INFO, payload), "info", 0)
