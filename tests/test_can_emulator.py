"""The simulated rig as a CANopen node in its own process (``labrig.sim.can_emulator``), driven by
CanOpenDAQ on FastSlcanBus across the pty exactly as a USB SLCAN adapter is; its calibration
fixture over SDO; the node's fail-safe when its host is killed.

Independent truth: the rig file's simulated rig (``sim:``: its true offsets, true c_p, backlash
gap), the sim's own outputs (0x2F00:03/:04, read over SDO from the child), the child process's
existence, and the node's own record of its host's last heartbeat. The sim in the child runs in
virtual time (one sample per SYNC), so nothing here depends on the machine's speed; waits are
bounded polls, never timing claims.
"""

from __future__ import annotations

import dataclasses
import signal
import struct
import subprocess
import sys

import pytest
from wait_helpers import alive
from wait_helpers import eventually as _eventually

import drivers.can.objects as obj
from drivers.can import CanOpenDAQ, CanSettings
from drivers.can.slcan import FastSlcanBus
from drivers.faults import LinkProtocol
from labrig import config
from labrig.config.sim import resolve, sim_config
from labrig.errors import BadInput
from labrig.sim import can_emulator


def eventually(what, timeout: float = 10.0, step: float = 0.01):
    """wait_helpers.eventually with this module's bound (a child process starts in seconds)."""
    return _eventually(what, timeout, step)


RIG = "solar-panel"
WATCHDOG = 0.5          # the node's consumer heartbeat time (wiring.watchdog): loose, for a loaded
ENABLE = 1 << 0         # machine. solar-panel's wiring: enable_bit 0, brake_bit 1
BRAKE = 1 << 1


def _cfg(watchdog: float = WATCHDOG) -> config.RigConfig:
    cfg = config.load(RIG)
    return dataclasses.replace(cfg, wiring=dataclasses.replace(cfg.wiring, watchdog=watchdog))


def _quiet(cfg: config.RigConfig) -> dict:
    """The rig file's sim without noise, drift or quantization: each pot reading a function of the
    mechanics alone (the node's INTEGER16 counts still quantize it, by ai_scale)."""
    return {**cfg.sim, "noise": [0.0], "drift": [0.0], "quantization": False}


def settings(cfg: config.RigConfig, channel: str) -> CanSettings:
    c = cfg.can
    return CanSettings(interface="slcan", channel=channel, node_id=c.node_id, host_id=c.host_id,
                       host_heartbeat_s=c.host_heartbeat, node_heartbeat_s=0.1,
                       consumer_timeout_s=cfg.wiring.watchdog, heartbeat_loss=10.0,
                       # no SYNC missed on a loaded machine: what is checked is the data
                       sync_window_s=1.0, sdo_timeout_s=1.0, device_type=c.device_type,
                       vendor_id=obj.LABRIG_VENDOR_ID, product_code=obj.LABRIG_PRODUCT_CODE,
                       ai_scale=tuple(c.ai_scale), ai_offset=tuple(c.ai_offset),
                       ao_scale=c.ao_scale, ao_offset=c.ao_offset)


def host_bus(channel: str) -> FastSlcanBus:
    return FastSlcanBus(channel, bitrate=1_000_000, sleep_after_open=0)


def daq_on(cfg: config.RigConfig, channel: str) -> CanOpenDAQ:
    return CanOpenDAQ(settings(cfg, channel), bus_factory=lambda: host_bus(channel))


def sim_outputs(channel: str, node_id: int) -> tuple[float, int]:
    """The command volts and output byte the child's simulated rig is driven with (0x2F00:03/:04
    over SDO, on a host bus of its own: the DAQ must be closed)."""
    import canopen

    net = canopen.Network(host_bus(channel))
    try:
        net.connect()
        node = net.add_node(node_id, str(obj.EDS_PATH))
        node.sdo.RESPONSE_TIMEOUT, node.sdo.MAX_RETRIES = 1.0, 1
        (ao,) = struct.unpack("<d", node.sdo.upload(obj.EMULATOR, obj.EMULATOR_AO))
        do = node.sdo.upload(obj.EMULATOR, obj.EMULATOR_DO)[0]
        return ao, do
    finally:
        net.disconnect()


def one_line(e: BaseException) -> str:
    text = str(e)
    assert "\n" not in text and "Traceback" not in text
    return text


@pytest.fixture(scope="module")
def emulated():
    """One CAN emulator child (noisy sim, as the rig file has it) shared by the module's tests."""
    cfg = _cfg()
    with can_emulator.spawn(cfg, seed=4) as dev:
        yield cfg, dev


# ---- the child: spawn, samples, commands, close ------------------------------------------------

def test_samples_carry_the_rigs_volts_and_a_command_moves_the_hub(emulated):
    cfg, dev = emulated
    res = resolve(cfg, sim_config(cfg))
    w = cfg.wiring
    daq = daq_on(cfg, dev.channel)
    with daq:
        rest = []
        for _ in range(100):
            daq.write([0.0], BRAKE)
            rest.append(daq.read(2.0).ai)
        # At rest (the hub at 0, pot_null 0): each channel reads its true offset, within the
        # drift's spread (a slow Gauss-Markov, ~constant over 0.1 s) and the noise of a mean of 100.
        for s, ch in enumerate([w.pot_channel, *w.strain_channels]):
            mean = sum(a[ch] for a in rest) / len(rest)
            tol = 4 * res.drift[s] + 4 * res.noise[s] / 10 + cfg.can.ai_scale[ch]
            assert mean == pytest.approx(res.offsets[s], abs=tol), (s, mean)
        pot0 = rest[-1][w.pot_channel]
        for _ in range(300):                # 0.3 s of sim time at 3 V, the amplifier enabled
            daq.write([3.0], ENABLE | BRAKE)
            s = daq.read(2.0)
        moved = (s.ai[w.pot_channel] - pot0) / (res.true_c_p * cfg.signal_chain.machine_unit)
        assert abs(moved) > 0.01            # rad: the motor turned the hub
        assert s.seq == 399
    # close: 0 V and the amplifier disabled, at the simulated rig itself
    assert sim_outputs(dev.channel, cfg.can.node_id) == (0.0, 0)


def test_the_device_says_it_is_an_emulator_and_names_the_rig(emulated):
    cfg, dev = emulated
    daq = daq_on(cfg, dev.channel)
    with daq:
        info = daq.info
    assert (info.emulated, info.rig, info.version) == (True, RIG, obj.OBJECT_MAP_VERSION)
    assert info.name == (f"CANopen node {cfg.can.node_id} vendor 0x{obj.LABRIG_VENDOR_ID:08x} "
                         f"product 0x{obj.LABRIG_PRODUCT_CODE:08x}")
    assert daq.port_name == f"slcan:{dev.channel} node {cfg.can.node_id}"


def test_close_ends_the_child_and_is_idempotent():
    dev = can_emulator.spawn(_cfg(), seed=1)
    assert dev.proc.poll() is None
    dev.close()
    assert dev.proc.poll() is not None
    dev.close()
    assert "labrig CAN emulator: 0 SYNCs served" in dev.stderr_tail


def test_the_child_dies_with_its_parent():
    code = ("import sys, time; from labrig import config; from labrig.sim import can_emulator; "
            "dev = can_emulator.spawn(config.load('solar-panel')); "
            "print(dev.proc.pid, flush=True); time.sleep(60)")
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        pid = int(parent.stdout.readline())
        assert alive(pid)
        parent.kill()                       # no clean-up of its own: the child must see it
        parent.wait()
        assert eventually(lambda: not alive(pid), timeout=5.0, step=0.05)
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
        parent.stdout.close()


@pytest.mark.parametrize("options, needle", [
    ({"offsets": [99.0]}, "sim.offsets"),
    ({"noise": "loud"}, "sim.noise"),
])
def test_a_bad_rig_document_is_bad_input_in_one_line(options, needle):
    cfg = _cfg()
    with pytest.raises(BadInput) as ei:
        can_emulator.spawn(cfg, sim_options={**cfg.sim, **options})
    text = one_line(ei.value)
    assert text.startswith("the simulated rig's CAN emulator did not start: ") and needle in text


def test_a_rig_whose_wiring_does_not_fit_the_node_is_bad_input():
    cfg = _cfg()
    cfg = dataclasses.replace(cfg, wiring=dataclasses.replace(cfg.wiring, motor_channel=1))
    with pytest.raises(BadInput) as ei:
        can_emulator.spawn(cfg)
    assert "wiring.motor_channel" in one_line(ei.value)


# ---- the calibration fixture over SDO ----------------------------------------------------------

def test_fixture_points_over_sdo_read_the_rigs_true_c_p_and_offsets():
    cfg = _cfg()
    quiet = _quiet(cfg)
    res = resolve(cfg, sim_config(cfg, quiet))
    pot = cfg.wiring.pot_channel
    volts_per_rad = res.true_c_p * cfg.signal_chain.machine_unit     # Eq. 21 at the ADC
    half_gap = 0.5 * quiet["backlash"]["gap"]       # an angle's mark is on the drive side
    lsb = cfg.can.ai_scale[pot]                     # the node's INTEGER16 counts
    # (op, value, approach, the hub's true angle): from below the hub rests half a gap behind
    points = [("angle", 0.3, 1, 0.3 - half_gap), ("angle", 0.3, -1, 0.3 + half_gap),
              ("rest", 0.0, 0, 0.0), ("angle", -0.2, 1, -0.2 - half_gap)]
    with can_emulator.spawn(cfg, seed=2, sim_options=quiet, fixture=True) as dev:
        daq = daq_on(cfg, dev.channel)
        with daq:
            assert daq.info.emulated
            for op, value, direction, hub in points:
                first = daq.fixture(op, value, direction)
                for k in range(3):          # clamped: every sample after the point reads it
                    daq.write([0.0], BRAKE)
                    s = daq.read(2.0)
                    assert s.seq == first + k
                    assert s.ai[pot] == pytest.approx(volts_per_rad * hub + res.offsets[0],
                                                      abs=lsb / 2 + 1e-9), (op, value, direction)
            with pytest.raises(LinkProtocol) as ei:
                daq.fixture("angle", float("nan"), 1)
            text = one_line(ei.value)
            assert "refused the fixture angle nan" in text and "must be a finite number" in text
            daq.fixture("release")
            daq.write([0.0], BRAKE)
            assert daq.read(2.0).status == 0        # the stream goes on
    assert "4 fixture points" not in dev.stderr_tail and "5 fixture points" in dev.stderr_tail


# ---- the host killed: the node's consumer heartbeat --------------------------------------------

HOST = """
import sys
from drivers.can import CanOpenDAQ, CanSettings
from drivers.can.slcan import FastSlcanBus
from drivers.faults import LinkProtocol
ch, timeout = sys.argv[1], float(sys.argv[2])
s = CanSettings(interface="slcan", channel=ch, node_id=1, host_heartbeat_s=0.02,
                node_heartbeat_s=0.1, consumer_timeout_s=timeout, heartbeat_loss=10.0,
                sync_window_s=1.0, sdo_timeout_s=1.0)
daq = CanOpenDAQ(s, bus_factory=lambda: FastSlcanBus(ch, bitrate=1000000, sleep_after_open=0))
daq.open()
daq.write([2.0], 3)
daq.read(2.0)
print("armed", flush=True)
while True:
    daq.write([2.0], 3)
    daq.read(2.0)
"""
CONSUMER_S = 0.2        # the node's consumer heartbeat time the host writes to 0x1016
# How late after its deadline the node's thread may apply the fail-safe: it sleeps until the
# deadline (its recv timeout is cut to it), so this is only the wake-up of a thread on a loaded
# 2-core machine, taken generously.
MARGIN_S = 0.25


def test_a_killed_host_leaves_the_node_at_0_v_disabled_within_its_heartbeat_time():
    from labrig.sim.can_node import CanOpenNode
    from labrig.sim.daq import RigSim
    from labrig.sim.slcan_device import SlcanDeviceBus

    cfg = _cfg()
    sim = RigSim(cfg, seed=5)
    node = CanOpenNode(sim, SlcanDeviceBus.on_new_pty(), node_id=1).start()
    host = subprocess.Popen([sys.executable, "-c", HOST, node.bus.port, repr(CONSUMER_S)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert host.stdout.readline() == "armed\n", host.stderr.read()
        assert eventually(lambda: node.outputs[1] == ENABLE | BRAKE and node.outputs[0] > 1.9)
        assert sim.outputs.amplifier_live and node.heartbeat_events == 0
        host.kill()                                     # kill -9: no close, no NMT, nothing
        host.wait()
        assert eventually(lambda: node.heartbeat_events >= 1)
        assert node.outputs == (0.0, 0)
        out = sim.outputs
        assert (out.ao, out.do, out.amplifier_live, out.brake_engaged) == ((0.0,), 0, False, True)
        late = node.fail_safe_at - node.last_host_heartbeat
        assert CONSUMER_S <= late <= CONSUMER_S + MARGIN_S, late
        assert node.state == obj.STATE_PRE_OPERATIONAL      # 0x1029:01 = 0, as the host set it
    finally:
        if host.poll() is None:
            host.kill()
            host.wait()
        host.stdout.close()
        host.stderr.close()
        node.stop()
    assert node.error is None


# ---- labrig emulate --can: by hand ---------------------------------------------------------------

def test_serving_on_a_new_pty_prints_the_channel_and_ctrl_c_ends_it():
    proc = subprocess.Popen([sys.executable, "-m", "labrig.sim.can_emulator", "--rig", RIG],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith(f"serving {RIG} as CANopen node 1 on /dev/pts/"), line
        channel = line.split(" on ", 1)[1].split(":", 1)[0]
        assert (f"labrig slew --backend can --can-interface slcan --can-channel {channel} "
                f"--rig {RIG}") in line
        daq = daq_on(_cfg(), channel)           # the host writes the consumer time (loose)
        with daq:
            assert daq.info.emulated and daq.info.rig == RIG
            daq.write([0.0], BRAKE)
            assert daq.read(2.0).seq == 0
        proc.send_signal(signal.SIGINT)
        assert proc.wait(30) == 130
        assert "labrig CAN emulator: 1 SYNCs served" in proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()


def test_serving_a_bad_rig_by_hand_is_bad_input():
    with pytest.raises(BadInput):
        can_emulator.serve_on_new_pty("no-such-rig")
    out = subprocess.run([sys.executable, "-m", "labrig.sim.can_emulator", "--rig", "no-such-rig"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and out.stderr.startswith("error: ")
    assert len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.stderr
