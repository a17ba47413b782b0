"""CanOpenDAQ against the emulated CiA 401 node (labrig.sim.can_node) on python-can's virtual bus.

Independent truth: the node's object dictionary (what the host wrote at open, read on the node's
side), the sim's own sample behind each TPDO and its outputs (what the node applied), and the
CiA 301 behaviour the node implements (fail-safe on a lost consumer heartbeat). The node runs in
a thread of its own, stopped by the fixture; the sim is in virtual time (one sample per SYNC).
"""

from __future__ import annotations

import dataclasses
import struct
import time
import uuid

import can
import pytest
from wait_helpers import eventually

import drivers.can.objects as obj
from drivers.can import CanOpenDAQ, CanSettings
from drivers.faults import DeviceFault, Disconnected, DroppedSamples, LinkProtocol
from drivers.sample import DeviceStatus
from labrig import config
from labrig.sim import RigSim
from labrig.sim.can_node import DEFAULT_SCALE, CanOpenNode

NODE = 5
IDENTITY = (0x0000ABCD, 0x00004010, 0x00010002, 0x12345678)
# Generous against a loaded machine's stalls; the fail-safe test waits for it, never times it.
TIMING = {"host_heartbeat_s": 0.02, "node_heartbeat_s": 0.05, "consumer_timeout_s": 0.25,
          "sync_window_s": 0.2}
ENABLE, BRAKE = 1 << 0, 1 << 1      # steel-beam's wiring: enable_bit 0, brake_bit 1


def _rig() -> config.RigConfig:
    cfg = config.load("steel-beam")
    return dataclasses.replace(cfg, wiring=dataclasses.replace(cfg.wiring, watchdog=2.0))


class Rig:
    """A node on a fresh virtual channel and the host's settings for it."""

    def __init__(self, **node_kw) -> None:
        self.channel = f"labrig-test-{uuid.uuid4().hex}"
        self.sim = RigSim(_rig(), seed=3)
        self.node = CanOpenNode(self.sim, can.Bus(interface="virtual", channel=self.channel),
                                node_id=NODE, identity=IDENTITY, **node_kw)
        self.node.start()
        self.settings = CanSettings(interface="virtual", channel=self.channel, node_id=NODE,
                                    vendor_id=IDENTITY[0], product_code=IDENTITY[1],
                                    revision=IDENTITY[2], serial_number=IDENTITY[3], **TIMING)
        self.daq = CanOpenDAQ(self.settings)

    def od(self, index: int, sub: int) -> bytes:
        return self.node.local.get_data(index, sub)

    def stop(self) -> None:
        try:
            self.daq.close()
        finally:
            self.node.stop()
        if self.node.error is not None:
            raise AssertionError(f"the node's thread failed: {self.node.error!r}")


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.stop()            # pytest runs a fixture's teardown whether or not the test passed


def one_line(e: BaseException) -> str:
    text = str(e)
    assert "\n" not in text and "Traceback" not in text
    return text


# ---- set-up -------------------------------------------------------------------------------------

def test_open_writes_the_object_map_and_starts_the_node(rig):
    rig.daq.open()
    assert rig.node.state == obj.STATE_OPERATIONAL
    u8 = lambda i, s: rig.od(i, s)[0]                           # noqa: E731
    u32 = lambda i, s: struct.unpack("<I", rig.od(i, s))[0]     # noqa: E731
    for label, comm, mapping, base, trans, entries in obj.PDO_SET:
        assert u32(comm, 1) == base + NODE, label               # valid (bit 31 clear)
        assert u8(comm, 2) == trans, label
        assert u8(mapping, 0) == len(entries), label
        assert [u32(mapping, k) for k in range(1, len(entries) + 1)] == list(entries)
    assert struct.unpack("<H", rig.od(obj.PRODUCER_HEARTBEAT, 0))[0] == 50
    assert u32(obj.CONSUMER_HEARTBEAT, 1) == (127 << 16) | 250
    assert u8(obj.ERROR_BEHAVIOUR, 1) == 0
    assert (u8(obj.AO_ERROR_MODE, 1), rig.od(obj.AO_ERROR_VALUE, 1)) == (1, b"\0\0\0\0")
    assert (u8(obj.DO_ERROR_MODE, 1), u8(obj.DO_ERROR_VALUE, 1)) == (0xFF, 0)
    # 0 V and the amplifier disabled once open returns
    assert eventually(lambda: rig.node.rpdos >= 2)
    out = rig.sim.outputs
    assert (out.ao, out.do, out.amplifier_live) == ((0.0,), 0, False)


@pytest.mark.parametrize("field, value, expect", [
    ("product_code", 0x4011, "0x1018:02 (product code) is 0x00004010, the settings expect "
                             "0x00004011"),
    ("serial_number", 1, "0x1018:04 (serial number) is 0x12345678"),
    ("device_type", 0x00030191, "device type 0x1000 is 0x000f0191, the settings expect "
                                "0x00030191"),
])
def test_a_node_that_is_not_the_one_configured_is_one_line_and_nothing_armed(
        rig, field, value, expect):
    daq = CanOpenDAQ(dataclasses.replace(rig.settings, **{field: value}))
    with pytest.raises(LinkProtocol) as ei:
        daq.open()
    text = one_line(ei.value)
    assert expect in text and f"node {NODE}" in text
    assert not daq.is_open
    assert rig.node.state == obj.STATE_PRE_OPERATIONAL      # never started
    assert rig.sim.outputs.do == 0 and rig.node.rpdos == 0
    rig.daq.open()                                          # the bus was released: usable again
    assert rig.node.state == obj.STATE_OPERATIONAL


def test_no_node_at_that_id_is_disconnected_in_one_line(rig):
    daq = CanOpenDAQ(dataclasses.replace(rig.settings, node_id=9, sdo_timeout_s=0.05))
    with pytest.raises(Disconnected) as ei:
        daq.open()
    text = one_line(ei.value)
    assert "no CANopen node 9 answered" in text and rig.channel in text


def test_an_unknown_interface_is_disconnected_in_one_line():
    daq = CanOpenDAQ(CanSettings(interface="no-such-interface", channel="x"))
    with pytest.raises(Disconnected) as ei:
        daq.open()
    assert "cannot open CAN interface 'no-such-interface' channel 'x'" in one_line(ei.value)


def test_an_sdo_abort_while_configuring_is_one_line(rig):
    # A node whose 0x1017 is read-only (a module without a producer heartbeat would abort so).
    rig.node.local.object_dictionary[obj.PRODUCER_HEARTBEAT].access_type = "ro"
    with pytest.raises(LinkProtocol) as ei:
        rig.daq.open()
    text = one_line(ei.value)
    assert "aborted writing producer heartbeat 0x1017" in text and "0x06010002" in text
    assert rig.node.state == obj.STATE_PRE_OPERATIONAL and not rig.daq.is_open


# ---- the cyclic phase ---------------------------------------------------------------------------

def test_samples_carry_the_sims_volts_and_inputs(rig):
    rig.daq.open()
    seqs = []
    for _ in range(50):
        rig.daq.write([0.0], 0)
        s = rig.daq.read(1.0)
        truth = rig.node.last_sample        # what the sim's converters read at that SYNC
        assert truth is not None
        assert s.ai.tolist() == pytest.approx(truth.ai.tolist(), abs=DEFAULT_SCALE / 2 + 1e-12)
        assert s.di == truth.di & 0xFF
        seqs.append(s.seq)
    assert seqs == list(range(50))
    assert rig.node.syncs == 50


def test_commands_reach_the_sims_amplifier_and_move_the_hub(rig):
    rig.daq.open()
    theta0 = rig.sim.truth().theta
    for _ in range(200):
        rig.daq.write([1.5], ENABLE | BRAKE)
        rig.daq.read(1.0)
    out = rig.sim.outputs
    assert out.ao[0] == pytest.approx(1.5, abs=DEFAULT_SCALE)
    assert out.do == ENABLE | BRAKE and out.amplifier_live and not out.brake_engaged
    assert abs(rig.sim.truth().theta - theta0) > 1e-3      # the motor turned the hub


def test_close_zeroes_the_outputs_and_leaves_the_node_pre_operational(rig):
    rig.daq.open()
    rig.daq.write([2.0], ENABLE | BRAKE)
    assert eventually(lambda: rig.sim.outputs.amplifier_live)
    rig.daq.close()
    assert eventually(lambda: rig.node.state == obj.STATE_PRE_OPERATIONAL)
    out = rig.sim.outputs
    assert (out.ao, out.do, out.amplifier_live, out.brake_engaged) == ((0.0,), 0, False, True)


def test_keep_safe_keeps_the_node_fed_while_the_host_waits(rig):
    rig.daq.open()
    with rig.daq.keep_safe():
        time.sleep(3 * TIMING["consumer_timeout_s"])
    assert rig.node.heartbeat_events == 0 and rig.node.state == obj.STATE_OPERATIONAL
    rig.daq.write([0.0], 0)
    rig.daq.read(1.0)


def test_a_host_that_stops_is_made_safe_by_the_nodes_consumer_heartbeat(rig):
    rig.daq.open()
    rig.daq.write([3.0], ENABLE | BRAKE)
    assert eventually(lambda: rig.sim.outputs.amplifier_live)
    # The host stops: no more writes, so no more heartbeats (as a killed process).
    assert eventually(lambda: rig.node.heartbeat_events >= 1)
    out = rig.sim.outputs
    assert (out.ao, out.do, out.amplifier_live, out.brake_engaged) == ((0.0,), 0, False, True)
    assert rig.node.state == obj.STATE_PRE_OPERATIONAL     # 0x1029:01 = 0
    assert obj.EMCY_HEARTBEAT in rig.node.emcys
    with pytest.raises(DeviceFault) as ei:                  # the host learns it at its next read
        rig.daq.read(0.5)
    assert "EMCY 0x8130" in one_line(ei.value) or "left operational" in str(ei.value)


def test_an_emcy_is_a_device_fault_naming_its_code_and_meaning(rig):
    rig.daq.open()
    rig.daq.write([0.0], 0)
    rig.daq.read(1.0)
    rig.node.emcy(0x3210)                                   # CiA 301: DC link over-voltage
    with pytest.raises(DeviceFault) as ei:
        for _ in range(100):
            rig.daq.write([0.0], 0)
            rig.daq.read(1.0)
    text = one_line(ei.value)
    assert "EMCY 0x3210" in text and "oltage" in text


def test_a_tpdo_of_the_wrong_length_is_a_link_protocol_fault(rig):
    rig.daq.open()
    rig.daq.write([0.0], 0)
    rig.daq.read(1.0)
    rig.node.replace_tpdo2(b"\1\2\3")
    with pytest.raises(LinkProtocol) as ei:
        rig.daq.read(1.0)
    text = one_line(ei.value)
    assert "TPDO2 (COB-ID 0x285)" in text and "3 bytes (010203)" in text


def test_a_tpdo_that_answers_an_earlier_sync_is_not_taken_for_the_next(rig):
    rig.daq.open()
    rig.daq.read(1.0)
    with can.Bus(interface="virtual", channel=rig.channel) as rogue:   # a late, stale TPDO2
        rogue.send(can.Message(arbitration_id=obj.tpdo2(NODE), data=bytes(8),
                               is_extended_id=False))
        s = rig.daq.read(1.0)         # the virtual bus queued it at send, before this SYNC
    assert s.ai.tolist() == pytest.approx(rig.node.last_sample.ai.tolist(),
                                          abs=DEFAULT_SCALE / 2 + 1e-12)
    assert rig.daq.late_tpdos == 1


def test_a_sync_the_node_misses_is_a_gap_in_seq(rig):
    # Two windows pass inside one read, without writes: short enough for the node's consumer.
    rig.daq = CanOpenDAQ(dataclasses.replace(rig.settings, sync_window_s=0.05))
    rig.daq.open()
    first = rig.daq.read(1.0)
    rig.node.skip_syncs(2)
    with pytest.raises(DroppedSamples) as ei:
        rig.daq.read(1.0)
    assert ei.value.count == 2 and ei.value.sample.seq == first.seq + 3


# ---- bad input ---------------------------------------------------------------------------------

def test_frames_not_for_the_host_are_ignored_and_reads_go_on(rig):
    rig.daq.open()
    with can.Bus(interface="virtual", channel=rig.channel) as other:
        for m in (can.Message(arbitration_id=0x123, data=b"\xff" * 8, is_extended_id=False),
                  can.Message(arbitration_id=obj.emcy(NODE), is_remote_frame=True,
                              is_extended_id=False),
                  can.Message(arbitration_id=0x1ABCDEF, data=b"\1", is_extended_id=True),
                  can.Message(arbitration_id=obj.heartbeat(9), data=b"", is_extended_id=False)):
            other.send(m)
        for _ in range(5):
            rig.daq.write([0.0], 0)
            rig.daq.read(1.0)


@pytest.mark.parametrize("cob, data, expect", [
    (obj.emcy(NODE), b"\x10\x32\x01", "EMCY (COB-ID 0x085) from node 5"),
    (obj.heartbeat(NODE), b"\x05\x05", "heartbeat (COB-ID 0x705) from node 5"),
])
def test_a_malformed_frame_at_the_nodes_id_is_one_line(rig, cob, data, expect):
    rig.daq.open()
    with can.Bus(interface="virtual", channel=rig.channel) as rogue:
        rogue.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
        with pytest.raises(LinkProtocol) as ei:
            rig.daq.read(1.0)
    text = one_line(ei.value)
    assert expect in text and data.hex() in text


def test_the_node_ignores_garbage_and_keeps_serving(rig):
    with can.Bus(interface="virtual", channel=rig.channel) as rogue:
        for cob, data in ((obj.SDO_RX_BASE + NODE, b""), (obj.SDO_RX_BASE + NODE, b"\x40"),
                          (obj.NMT, b""), (obj.NMT, b"\x01"), (obj.rpdo2(NODE), b"\1\2\3"),
                          (obj.SYNC, b"\0" * 8)):
            rogue.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
        rig.daq.open()                         # the node still answers SDO and NMT
    rig.daq.write([0.0], 0)
    rig.daq.read(1.0)
    assert rig.node.error is None and rig.node.ignored >= 2


# ---- who the node is, and the emulator's fixture ------------------------------------------------

def test_a_node_without_the_emulators_objects_is_hardware_and_has_no_fixture(rig, caplog):
    with caplog.at_level("INFO", logger="canopen"):
        rig.daq.open()
    info = rig.daq.info
    assert (info.emulated, info.rig) == (False, "")
    assert info.name == f"CANopen node {NODE} vendor 0x0000abcd product 0x00004010"
    # its abort "object does not exist" is the answer, not a failure worth a line on the screen
    assert not [r for r in caplog.records if r.levelname in ("WARNING", "ERROR")]
    with pytest.raises(RuntimeError,
                       match=f"the node on virtual:{rig.channel} node {NODE} is not an emulator"):
        rig.daq.fixture("rest")
    assert rig.node.fixtures == 0
    rig.daq.write([0.0], 0)
    rig.daq.read(1.0)


@pytest.fixture
def emulated_rig():
    r = Rig(emulated=True)
    yield r
    r.stop()


def test_an_emulated_nodes_fixture_sets_the_point_before_the_next_sample(emulated_rig):
    rig = emulated_rig
    rig.daq.open()
    assert rig.daq.info.emulated and rig.daq.info.rig == "steel-beam"
    rig.daq.write([0.0], 0)
    before = rig.daq.read(1.0)
    half_gap = 0.5 * rig.sim.config.backlash.gap
    # (a guard, not a figure: the clamp's transitions are built in the node's fixture call,
    # which takes seconds on a loaded machine)
    first = rig.daq.fixture("angle", 0.25, -1, timeout=10.0)
    # applied at the confirmation: the sim's hub is there before the host's next SYNC
    assert rig.sim.truth().theta == pytest.approx(0.25 + half_gap, abs=1e-12)
    assert rig.node.syncs == before.seq + 1                 # no SYNC while it was set
    rig.daq.write([0.0], 0)
    s = rig.daq.read(1.0)
    assert s.seq == first == before.seq + 1
    assert s.ai.tolist() == pytest.approx(rig.node.last_sample.ai.tolist(),
                                          abs=DEFAULT_SCALE / 2 + 1e-12)
    rig.daq.fixture("load", -0.5, timeout=10.0)
    assert rig.sim.fixture.load == -0.5 and rig.sim.fixture.clamped
    rig.daq.fixture("release", timeout=10.0)
    assert not rig.sim.fixture.clamped and rig.sim.fixture.load == 0.0
    assert rig.node.fixtures == 3


def test_a_fixture_that_takes_long_keeps_the_node_fed(emulated_rig):
    rig = emulated_rig
    rig.daq.open()
    slow = rig.sim.fixture.set_point

    def set_point(*args):               # the node's thread busy for 3 consumer times
        time.sleep(3 * TIMING["consumer_timeout_s"])
        slow(*args)

    rig.sim.fixture.set_point = set_point
    rig.daq.fixture("rest", timeout=5.0)
    # the heartbeats the host sent meanwhile were queued for the node: judged on arrival
    assert rig.node.fixtures == 1 and rig.node.rpdos > 2
    rig.daq.write([0.0], 0)
    rig.daq.read(1.0)


def test_a_refused_or_unanswered_fixture_is_one_line(emulated_rig):
    rig = emulated_rig
    rig.daq.open()
    with pytest.raises(LinkProtocol) as ei:
        rig.daq.fixture("deflection", float("inf"))
    text = one_line(ei.value)
    assert "refused the fixture deflection inf" in text and "0x08000020" in text
    assert "tip deflection must be a finite number" in text
    with pytest.raises(ValueError):
        rig.daq.fixture("twist", 1.0)
    rig.node.stop()                      # the node gone: nothing answers
    with pytest.raises(LinkProtocol) as ei:
        rig.daq.fixture("rest", timeout=0.2)
    assert "no SDO answer to the fixture rest 0 from" in one_line(ei.value)


def test_the_nodes_own_identity_is_the_eds_and_the_emulators_objects_are_not_in_it():
    import canopen

    od = canopen.import_od(str(obj.EDS_PATH), NODE)
    assert [od[obj.IDENTITY][k].default for k in range(1, 5)] == [
        obj.LABRIG_VENDOR_ID, obj.LABRIG_PRODUCT_CODE, obj.LABRIG_REVISION,
        obj.LABRIG_SERIAL_NUMBER]
    assert not [i for i in od.indices if 0x2000 <= i <= 0x5FFF]   # manufacturer-specific: none


def test_the_link_fixture_setter_sets_points_through_can_and_refuses_hardware(rig):
    from types import SimpleNamespace

    from calibration.points import Point
    from labrig.errors import BadInput
    from labrig.sim.setter import LinkFixtureSetter

    rig.daq.open()
    with pytest.raises(BadInput, match=f"the device on virtual:{rig.channel} node {NODE} is not "
                                       "an emulator"):
        LinkFixtureSetter(SimpleNamespace(daq=rig.daq, backend="can"))
    emu = Rig(emulated=True)
    try:
        emu.daq.open()
        setter = LinkFixtureSetter(SimpleNamespace(daq=emu.daq, backend="can"))
        setter.set(Point("angle", -0.15, 1))
        half_gap = 0.5 * emu.sim.config.backlash.gap
        assert emu.sim.truth().theta == pytest.approx(-0.15 - half_gap, abs=1e-12)
        setter.finish()                              # the release
        assert not emu.sim.fixture.clamped and setter.release_error is None
    finally:
        emu.stop()


# ---- identify, a converter's offset, overrange -----------------------------------------------

def test_identify_checks_the_node_and_writes_nothing(rig):
    before = {k: rig.od(*k) for k in ((obj.PRODUCER_HEARTBEAT, 0), (obj.CONSUMER_HEARTBEAT, 1),
                                      (obj.AO_ERROR_MODE, 1))}
    info = rig.daq.identify()
    assert info.name == f"CANopen node {NODE} vendor 0x0000abcd product 0x00004010"
    assert not info.emulated and not rig.daq.is_open
    # Nothing configured, nothing started: the node as it booted.
    assert {k: rig.od(*k) for k in before} == before
    assert rig.node.state == obj.STATE_PRE_OPERATIONAL and rig.node.rpdos == 0
    wrong = CanOpenDAQ(dataclasses.replace(rig.settings, revision=7))
    with pytest.raises(LinkProtocol, match=r"0x1018:03 \(revision\) is 0x00010002"):
        wrong.identify()
    rig.daq.open()                      # the bus was released both times
    assert rig.daq.identify() is rig.daq.info


def test_a_converters_offset_makes_0_v_a_count_other_than_0(rig):
    # A 0-10 V output module read as ±5 V around mid-scale: count 0 is 5 V, 0 V is count -16384.
    s = dataclasses.replace(rig.settings, ao_scale=DEFAULT_SCALE / 2, ao_offset=2.5)
    daq = CanOpenDAQ(s)
    daq.open()
    try:
        zero = struct.unpack("<h", rig.od(obj.AO_16, 1))[0]
        fail_safe = struct.unpack("<i", rig.od(obj.AO_ERROR_VALUE, 1))[0]
        want = round(-2.5 / (DEFAULT_SCALE / 2))
        assert zero == fail_safe == want == -16384
        daq.write([0.0], 0)
        assert eventually(lambda: rig.node.rpdos >= 2)
        # the node's DAC (its own data sheet: DEFAULT_SCALE, no offset) holds the count written
        assert rig.node.outputs[0] == pytest.approx(want * DEFAULT_SCALE)
    finally:
        daq.close()


def test_an_overrange_emcy_is_the_overrange_status(rig):
    rig.daq.open()
    rig.daq.write([0.0], 0)
    rig.daq.read(1.0)
    rig.node.emcy(obj.EMCY_INPUT_OVERRANGE)
    with pytest.raises(DeviceFault) as ei:
        for _ in range(100):
            rig.daq.write([0.0], 0)
            rig.daq.read(1.0)
    assert ei.value.status & DeviceStatus.OVERRANGE
    assert f"EMCY 0x{obj.EMCY_INPUT_OVERRANGE:04X}" in one_line(ei.value)


@pytest.mark.parametrize("interface, stops", [("socketcan", True), ("virtual", False)])
def test_a_bus_off_error_frame_on_socketcan_is_a_disconnect(rig, interface, stops):
    # socketcan reports the controller's state in error frames (linux/can/error.h): bus-off is
    # class 0x40. Another interface's error frame has no such meaning: counted only.
    chan = rig.channel
    daq = CanOpenDAQ(dataclasses.replace(rig.settings, interface=interface),
                     bus_factory=lambda: can.Bus(interface="virtual", channel=chan))
    daq.open()
    try:
        daq.write([0.0], 0)
        daq.read(1.0)
        with can.Bus(interface="virtual", channel=chan) as other:
            other.send(can.Message(arbitration_id=0x40, data=bytes(8), is_error_frame=True,
                                   is_extended_id=False))
        daq.write([0.0], 0)
        if stops:
            with pytest.raises(Disconnected) as ei:
                daq.read(1.0)
            assert "is bus-off (error frame 0x40)" in one_line(ei.value)
        else:
            daq.read(1.0)
            assert daq.error_frames == 1
    finally:
        daq.close()
