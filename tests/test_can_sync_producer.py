"""``can.sync_producer: node``: the I/O node produces SYNC (CiA 301 0x1005 bit 30, 0x1006 the
loop's period in µs) and the host, sending none, is paced by the samples' arrival, as with the
serial device (``drivers.can.daq``; the emulated node's side: ``labrig.sim.can_node``).

Independent truth: the same slew on ``--backend sim --virtual`` (the same physics: the node's sim
advances one sample per SYNC it produces), the simulated rig's true c_p and c_s, and what the node
itself holds and did (its object dictionary, the SYNCs it produced, the outputs it applies).
Watchdogs loosened (tests/rig_helpers.py): a loaded test machine's stalls are not what these
tests are about.
"""

from __future__ import annotations

import json
import threading
import uuid

import can
import pytest

import drivers.can.objects as obj
from drivers.can import CanOpenDAQ, CanSettings
from labrig import config
from labrig.cli import main
from labrig.record import load
from labrig.sim import RigSim
from labrig.sim.can_node import CanOpenNode

from can_slew_helpers import SEED, assert_recovers_true_constants, calibrated_panel
from can_slew_helpers import slew_json as _slew
from rig_helpers import loose_rig_file

ARMED_AFTER = 1500      # SYNCs: past bias removal (500) and preflight, well into the slew

pytestmark = pytest.mark.usefixtures("no_python_can_config")


@pytest.fixture(scope="module")
def panel(tmp_path_factory):
    """The solar panel's rig file (watchdogs loosened), its copy with the node producing SYNC,
    and a calibration of its simulated rig."""
    d = tmp_path_factory.mktemp("can-node-sync")
    rig, cal = calibrated_panel(d)
    text = rig.read_text(encoding="utf-8")
    assert text.rstrip().splitlines()[-1].startswith("  ")      # the can: section is the last
    node = d / "solar-panel-node-sync.yaml"
    node.write_text(text + "  sync_producer: node\n", encoding="utf-8")
    return rig, node, cal


# figure: (absolute, relative) bound on what the node's clock changes against the sim's lock
# step: a command applied on reception acts 0-1 periods after its sample's SYNC (the host's
# latency, not a fixed delay), and a tick the loaded host is late for acts on the newest sample
# (skipped ones). Measured on this machine: 30.157° vs 30.138°, overshoot 1.878° vs 1.972°,
# settling 4.178 s vs 4.243 s, peak root strain 457.0 vs 455.8 µε. The final angle is where the
# hub sticks, which moves with the host's latency: 30.056° in one run under load (load average ~2,
# 2026-12-17) against the sim's 30.138°, so its bound is 0.1° (the issue's own: within 0.2° of 30°).
NODE_PACED = {"final_angle_deg": (0.1, 0), "overshoot_deg": (0.3, 0),
              "settling_time_s": (0.3, 0), "peak_root_strain": (0, 0.03),
              "peak_command_v": (0, 0.02)}


def test_a_slew_paced_by_the_nodes_sync_lands_as_the_sims(panel, capsys):
    rig, node, cal = panel
    capsys.readouterr()
    got = _slew(capsys, node, cal, "--backend", "can-emulator")
    sim = _slew(capsys, rig, cal, "--backend", "sim", "--virtual")
    assert got["loop"]["paced_by"] == "device"        # the node's SYNC paced it, not the host
    assert abs(got["final_angle_deg"] - 30.0) < 0.2
    assert got["settling_time_s"] is not None
    for key, (abs_, rel) in NODE_PACED.items():
        assert got[key] == pytest.approx(sim[key], rel=rel, abs=abs_), key


class Node:
    """The emulated node on python-can's virtual bus in this process, served from its thread."""

    def __init__(self, rig, *, emulated: bool = False) -> None:
        self.channel = f"labrig-node-sync-{uuid.uuid4().hex}"
        self.sim = RigSim(config.load(rig), seed=SEED)
        if emulated:
            self.sim.fixture.warm()      # as the emulator's process does before it serves
        self.node = CanOpenNode(self.sim, can.Bus(interface="virtual", channel=self.channel,
                                                  ignore_config=True), node_id=1,
                                emulated=emulated).start()

    def argv(self, rig) -> list[str]:
        return ["--rig", str(rig), "--backend", "can", "--can-interface", "virtual",
                "--can-channel", self.channel]

    def stop(self) -> None:
        self.node.stop()
        assert self.node.error is None, self.node.error


@pytest.fixture(scope="module")
def can_calibration(panel, tmp_path_factory):
    """A calibration over CAN with the node producing SYNC (the fixture's SDO exchanges while its
    SYNCs go on), checked against the simulated rig's true constants."""
    _, rig, _ = panel
    out = tmp_path_factory.mktemp("can-cal") / "cal.yaml"
    n = Node(rig, emulated=True)
    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setenv("HOME", str(out.parent))
            code = main(["calibrate", *n.argv(rig), "--yes", "--points", "5", "--samples",
                         "100", "--out", str(out), "--json"])
    finally:
        n.stop()
    assert code == 0
    from calibration import results

    doc = results.read(out)
    sim = config.load(rig).sim
    assert doc["backend"] == "can" and doc["device"]["emulated"] is True
    assert_recovers_true_constants(doc["result"], sim)
    return out


def test_a_node_that_stops_producing_sync_stops_the_slew_at_0_v_disabled(panel, can_calibration,
                                                                         tmp_path, capsys):
    _, rig, _ = panel
    n = Node(rig, emulated=True)         # the calibration's device: an emulated node
    try:
        def stop_when_armed() -> None:
            pause = threading.Event()
            while n.node.syncs < ARMED_AFTER and not pause.wait(0.002):
                pass
            n.node.stop_sync()           # its SYNC timer dies; heartbeats go on

        t = threading.Thread(target=stop_when_armed, daemon=True)
        t.start()
        code = main(["slew", *n.argv(rig), "--calibration", str(can_calibration), "--deg", "20",
                     "--duration", "3", "--record", str(tmp_path), "--json"])
        t.join(5.0)
        seen = capsys.readouterr()
        assert seen.out, (code, seen.err[-3000:])
        out = json.loads(seen.out)
        run = load(out["record_dir"])
        assert code == 3, out
        # No SYNC for longer than wiring.max_sample_age: stale (the DAQ's line says why); the
        # loosened rig's loop watchdog is as long (1 s), so either may see the silence first.
        assert out["interlocks"][0] in ("stale_sample", "loop_watchdog"), out["interlocks"]
        assert run["command_v"][-1] == 0.0 and not run["amp_enabled"][-1]
        assert n.node.syncs >= ARMED_AFTER and run.n_rows < 3000     # ended mid-slew
        assert n.node.outputs == (0.0, 0)      # what the node applies: 0 V, amplifier disabled
    finally:
        n.stop()


def test_open_makes_the_node_the_sync_producer_and_close_clears_it(panel):
    _, rig, _ = panel
    n = Node(rig)
    spy = can.Bus(interface="virtual", channel=n.channel, ignore_config=True)
    try:
        daq = CanOpenDAQ(CanSettings(interface="virtual", channel=n.channel, node_id=1,
                                     bus_options=(("ignore_config", True),),
                                     sync_producer="node", sync_period_s=0.001,
                                     consumer_timeout_s=0.25, sync_window_s=0.05))
        assert daq.streams and daq.sample_clock_hz == 1000.0
        daq.open()
        try:
            assert n.node._u32(obj.COB_ID_SYNC, 0) == obj.SYNC | obj.SYNC_GENERATE
            assert n.node._u32(obj.COMM_CYCLE_PERIOD, 0) == 1000          # µs
            got = []
            for _ in range(20):
                daq.write([0.0], 0)
                got.append(daq.read(1.0))
            assert [s.seq for s in got] == list(range(got[0].seq, got[0].seq + 20))
        finally:
            daq.close()
        assert n.node._u32(obj.COB_ID_SYNC, 0) == obj.SYNC                 # bit 30 cleared
        # The NMT command that follows is served by the node's thread when it comes.
        left = threading.Event()
        for _ in range(500):
            if n.node.state == obj.STATE_PRE_OPERATIONAL or left.wait(0.002):
                break
        assert n.node.state == obj.STATE_PRE_OPERATIONAL
        produced = n.node.syncs_produced
    finally:
        n.stop()
    # Every SYNC on the bus was the node's: the host sent none.
    syncs = 0
    while (msg := spy.recv(0.0)) is not None:
        syncs += msg.arbitration_id == obj.SYNC
    spy.shutdown()
    assert syncs == produced > 0


@pytest.mark.parametrize("kw, needle", [
    ({"sync_producer": "both"}, "sync_producer must be host or node"),
    ({"sync_producer": "node", "command_at_sync": True}, "command_at_sync must be false"),
    ({"sync_producer": "node", "sync_period_s": 1 / 3000}, "whole microseconds"),
])
def test_bad_sync_producer_settings_are_one_line(kw, needle):
    with pytest.raises(ValueError) as e:
        CanSettings(**kw)
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_a_rig_files_bad_sync_producer_is_one_line_exit_2(tmp_path, capsys):
    rig = loose_rig_file(tmp_path, "steel-beam")
    bad = tmp_path / "bad.yaml"
    bad.write_text(rig.read_text(encoding="utf-8") + "  sync_producer: both\n", encoding="utf-8")
    assert main(["slew", "--rig", str(bad), "--backend", "can-emulator", "--deg", "5",
                 "--no-record"]) == 2
    err = capsys.readouterr().err.strip()
    assert "can.sync_producer" in err and "both" in err and len(err.splitlines()) == 1


class _Clock:
    """Monotonic seconds that move only when asked: each reading 1 µs on (a spin's readings),
    a wait by its length plus the oversleep set (a select timeout on a loaded machine)."""

    def __init__(self) -> None:
        self.t = 100.0
        self.oversleep = 0.0

    def __call__(self) -> float:
        self.t += 1e-6
        return self.t


class _QuietBus(can.BusABC):
    """Nothing comes from the host; the waits asked for and the frames sent, with their time."""

    def __init__(self, clock: _Clock) -> None:
        self.clock, self.waits, self.sent = clock, [], []
        super().__init__(channel="quiet")

    def recv(self, timeout=None):       # BusABC's would repeat the wait on the real clock
        self.waits.append(timeout)
        self.clock.t += (timeout or 0.0) + self.clock.oversleep
        return None

    def _recv_internal(self, timeout):
        raise AssertionError("recv is the fake's")

    def send(self, msg, timeout=None) -> None:
        self.sent.append((self.clock.t, msg.arbitration_id))


@pytest.mark.parametrize("spin_s", [0.0, 2e-4])
def test_a_producing_node_spins_to_its_sync_instant_when_asked(panel, spin_s):
    """With ``sync_spin_s`` the node waits for frames until that long before its SYNC instant,
    then spins to the instant: each SYNC leaves at its instant (within a clock reading), however
    late the wait wakes (300 µs here, short of the spin's start). Without it the wait runs to the
    instant and a late wake-up makes a late SYNC. A fake clock: logic, not timing."""
    _, rig, _ = panel
    clock = _Clock()
    bus = _QuietBus(clock)
    node = CanOpenNode(RigSim(config.load(rig), seed=SEED), bus, node_id=1, clock=clock,
                       own_bus=False, sync_spin_s=spin_s)
    node.local.set_data(obj.COB_ID_SYNC, 0, (obj.SYNC | obj.SYNC_GENERATE).to_bytes(4, "little"))
    node.local.set_data(obj.COMM_CYCLE_PERIOD, 0, (1000).to_bytes(4, "little"))
    node._configure()
    node.state = obj.STATE_PRE_OPERATIONAL       # SYNC only: no sample, no TPDO
    node._config_dirty = False
    clock.oversleep = 1e-4 if spin_s else 3e-4   # woken late: inside the spin window, or not
    instants = []
    for _ in range(200):
        instants.append(node._next_sync)
        while node.syncs_produced < len(instants):
            node.poll(0.01)
    bus.shutdown()
    sent = [t for t, cob in bus.sent if cob == obj.SYNC]
    assert len(sent) == 200
    lateness = [t - due for t, due in zip(sent, instants, strict=True)]
    assert min(lateness) >= 0.0                      # never before its instant
    if spin_s:
        assert max(lateness) < 3e-6                  # the spin's last reading
        assert all(w <= 1e-3 - spin_s + 1e-5 for w in bus.waits)
    else:
        assert min(lateness) >= 3e-4                 # the late wake-up, every period
