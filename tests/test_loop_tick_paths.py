"""The armed tick's own paths (issue 18: the drivers' and the loop's per-tick Python made cheaper)
against the general ones they stand for: the same values, the same faults, the same state after.

Each fast path — ``Rig.read_tick`` (engineering units without a Reading), ``Rig.command_volts``
(the command without an AmpOutput), ``Supervisor.limit_command_window`` (the command's limits and
the limit cycle's window in one call), ``DAQ.read``'s inlined sample check, ``Recorder
.append_values`` (a row as one struct pack) and ``labrig.loop.series.Table`` — is run beside its
general counterpart, or against the closed forms of Eqs. 21 and 24, on the same inputs.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.daq import Sample, SampleCheck, StaleSample
from drivers.faults import LimitSwitchTripped, OpenBridge, SensorRail
from labrig import config
from labrig.errors import RecordingError
from labrig.loop.series import Column, Table
from labrig.record import Recorder, load
from labrig.rig import build_rig
from labrig.safety import Supervisor
from tests.fake_daq import FakeDAQ


def _rig(name: str = "steel-beam"):
    return build_rig(config.load(name), "sim", seed=0)


def _idle_di(rig) -> int:
    """The digital inputs with both limit switches at their inactive level."""
    w = rig.cfg.wiring
    return 0 if w.limit_active_high else (1 << w.limit_low_bit) | (1 << w.limit_high_bit)


def _sample(rig, seq: int, volts: dict[int, float], di: int | None = None) -> Sample:
    di = _idle_di(rig) if di is None else di
    ai = np.zeros(rig.daq.n_ai)
    for k, v in volts.items():
        ai[k] = v
    return Sample(t=1e-3 * (seq + 1), seq=seq, ai=ai, di=di)


def test_read_tick_gives_eq21_and_eq24_and_the_reading_of_read_engineering():
    rig = _rig()
    w = rig.cfg.wiring
    rng = np.random.default_rng(3)
    pot, gauges = rig.pot, rig.gauges
    for seq in range(200):
        volts = {w.pot_channel: float(rng.uniform(-9.0, 9.0))}
        volts.update({ch: float(rng.uniform(-9.0, 9.0)) for ch in w.strain_channels})
        s = _sample(rig, seq, volts)
        theta, strains, low, high = rig.read_tick(s)
        # Eq. 21 nulled at theta_null; Eq. 24 after the amplifier (offset, gain·c_s)
        v_p = volts[w.pot_channel]
        assert theta == pot.theta_null + (v_p - pot.channel.offset_v) / pot.c_p
        assert strains == [(volts[ch] - g.channel.offset_v) / (g.channel.gain * g.c_s)
                           for ch, g in zip(w.strain_channels, gauges)]
        assert (low, high) == (False, False) and type(strains) is list
        reading = rig.read_engineering(s)
        assert reading.theta == theta and reading.strains.tolist() == strains


def test_read_tick_follows_a_replaced_sensor():
    rig = _rig()
    w = rig.cfg.wiring
    s = _sample(rig, 0, {w.pot_channel: 1.0, **{ch: 0.5 for ch in w.strain_channels}})
    before = rig.read_tick(s)
    rig.pot = rig.pot.with_null(0.25)
    rig.gauges[0] = rig.gauges[0].zeroed([0.1, 0.1])
    theta, strains, _, _ = rig.read_tick(s)
    assert math.isclose(theta, before[0] + 0.25, rel_tol=0.0, abs_tol=1e-12)
    assert theta == rig.pot.read(s) and strains[0] == rig.gauges[0].read(s)
    assert strains[0] != before[1][0] and strains[1:] == before[1][1:]


def test_read_tick_raises_at_a_rail_as_the_sensors_do():
    rig = _rig()
    w = rig.cfg.wiring
    rail = 0.99 * rig.pot.channel.range_v
    with pytest.raises(SensorRail) as pot_rail:
        rig.read_tick(_sample(rig, 0, {w.pot_channel: rail}))
    assert not isinstance(pot_rail.value, OpenBridge)
    with pytest.raises(OpenBridge):
        rig.read_tick(_sample(rig, 1, {w.strain_channels[-1]: -rail}))
    with pytest.raises(SensorRail):                     # |V| >= rail_v is at the rail
        rig.read_tick(_sample(rig, 2, {w.pot_channel: rig.pot.rail_v}))
    below = math.nextafter(rig.pot.rail_v, 0.0)
    assert rig.read_tick(_sample(rig, 3, {w.pot_channel: below}))[0] == rig.pot.read(
        _sample(rig, 3, {w.pot_channel: below}))


def test_read_tick_debounces_and_trips_the_limit_switches():
    rig = _rig()
    w = rig.cfg.wiring
    idle = _idle_di(rig)
    active = idle ^ (1 << w.limit_low_bit)              # the low switch at its active level
    n = rig.limit_low.config.debounce
    for seq in range(n - 1):
        assert rig.read_tick(_sample(rig, seq, {}, di=active))[2] is False
    with pytest.raises(LimitSwitchTripped):
        rig.read_tick(_sample(rig, n, {}, di=active))
    assert rig.limit_low.tripped and rig.limit_low.count == n
    # latched: unchecked, the reading says so, and the count stays
    assert rig.read_tick(_sample(rig, n + 1, {}, di=idle), check_limits=False)[2] is True
    assert rig.limit_low.count == n and not rig.limit_high.tripped


def test_command_volts_writes_what_command_writes():
    results = []
    for fast in (False, True):
        rig = _rig()
        writes = []
        rig.daq._write = lambda ao, do, w=writes: w.append((ao.tolist(), do))
        # the clean case's hook (DAQ._write_floats, which RigSim takes): the floats themselves
        rig.daq._write_floats = lambda ao, do, w=writes: w.append((list(ao), do))
        rig.daq._is_open = True
        rig.amplifier.enable(release_brake=True)
        got = []
        for v in (0.0, 3.5, -1e3, 1e3, -0.0, 12.25, float(np.float64(2.0))):
            if fast:
                got.append(rig.command_volts(v))
            else:
                out = rig.command(v)
                got.append((out.armature_v, out.dac_v))
            got.append(rig.amplifier.last)
        rig.amplifier.disable()
        got.append(rig.command_volts(5.0) if fast else
                   (rig.command(5.0).armature_v, rig.amplifier.last.dac_v))
        got.append(rig.amplifier.last)
        results.append((got, writes))
    assert results[0] == results[1]
    got, writes = results[1]
    v_max = _rig().cfg.limits.motor_voltage
    assert got[4] == (-v_max, -v_max / _rig().cfg.signal_chain.motor_gain)
    assert writes[-1][0] == [0.0] and writes[-1][1] == 0 and writes[0][1] != 0


def test_command_volts_refuses_a_non_finite_command():
    rig = _rig()
    rig.amplifier.enable(release_brake=True)
    with pytest.raises(ValueError, match="finite"):
        rig.command_volts(math.nan)


def _sup(**kw):
    return Supervisor(soft_angle=(-1.0, 1.0), sensor_angle=(-2.0, 2.0), v_max=27.0,
                      slew_rate=kw.pop("slew_rate", 5000.0), dt=1e-3,
                      limit_cycle_window=kw.pop("limit_cycle_window", 0.05),
                      limit_cycle_fraction=0.5, **kw)


def test_limit_command_window_is_limit_command_then_check_limit_cycle():
    rng = np.random.default_rng(11)
    commands = rng.normal(0.0, 30.0, 4000)
    commands[1000:1200] = 100.0                        # held on the clamp: the window trips
    for slew_rate, window in ((5000.0, 0.05), (math.inf, 0.05), (2000.0, 0.05), (5000.0, None)):
        a = _sup(slew_rate=slew_rate, limit_cycle_window=window)
        b = _sup(slew_rate=slew_rate, limit_cycle_window=window)
        trips = 0
        for k, v in enumerate(commands.tolist()):
            x = np.float64(v) if k % 3 == 0 else v
            ea = a.limit_command(x)
            cycle = a.check_limit_cycle() is not None
            eb = b.limit_command_window(x)
            assert ea == eb and type(ea) is type(eb) and cycle is b.limit_cycling
            trips += cycle
            for f in ("clamps", "slew_limited", "last_command", "clamped_now",
                      "clamped_in_window", "_ring_i"):
                assert getattr(a, f, None) == getattr(b, f, None), f
                assert type(getattr(a, f, None)) is type(getattr(b, f, None)), f
        assert a.clamps > 0 and bytes(a._ring) == bytes(b._ring)
        assert (trips > 0) == (window is not None)
    with pytest.raises(ValueError, match="non-finite"):
        _sup().limit_command_window(math.inf)


def test_read_checks_the_age_of_a_sample_when_a_maximum_is_set():
    daq = FakeDAQ(sample_check=SampleCheck("fake", max_age_s=0.005))
    daq.open()
    for _ in range(3):
        daq.push()
        daq.read(0.01)
    daq.push()
    daq.advance(0.006)                  # the sample is now 6 ms old: stale at 5 ms
    with pytest.raises(StaleSample, match="old"):
        daq.read(0.01)
    daq.sample_check.max_age_s = None   # no maximum: the clock is not asked
    daq.push()
    daq.t = math.nan
    assert daq.read(0.01).seq == 4


COLS = {"t_s": "float64", "tick": "int64", "armed": "bool", "x": "float64"}


def test_append_values_records_what_append_records(tmp_path):
    rows = [(1e-3 * i, i, i % 3 == 0, math.sin(i) * 1e-7) for i in range(2500)]
    rows[7] = (rows[7][0], 7, np.bool_(True), "0.5")          # values only append's path takes
    rows[8] = (rows[8][0], 8.0, 1, 2)
    # batches ended by their row count, and by their age (flush_every_s) — the fast path's
    # inlined counting against append's
    for every_s in (None, 0.0105):
        runs, batches = [], []
        for name, fast in (("dict", False), ("values", True)):
            kw = {} if every_s is None else {"flush_every_s": every_s}
            with Recorder(tmp_path / f"{name}{every_s}", COLS, flush_every_rows=64, **kw) as rec:
                for k, r in enumerate(rows):
                    if fast and k % 500 != 1:
                        rec.append_values(r)
                    else:
                        rec.append(dict(zip(COLS, r)))
                    batches.append((fast, rec.n_rows, rec._n))     # rows in the open batch
            runs.append(load(tmp_path / f"{name}{every_s}"))
        for c in COLS:
            a, b = np.asarray(runs[0][c]), np.asarray(runs[1][c])
            assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), c
        assert np.asarray(runs[1]["x"])[7] == 0.5 and np.asarray(runs[1]["tick"])[8] == 8
        n = len(rows)
        assert [b[1:] for b in batches[:n]] == [b[1:] for b in batches[n:]]


def test_append_values_refuses_a_short_row_and_reports_a_bad_value_with_its_batch(tmp_path):
    with Recorder(tmp_path / "r", COLS, flush_every_rows=4) as rec:
        rec.append_values((0.0, 0, False, 1.0))
        with pytest.raises(RecordingError, match="3 values for 4 columns"):
            rec.append_values((0.0, 1, False))
        rec.append_values((1e-3, 1, True, 2.0))
        rec.append_values((2e-3, "two", True, 3.0))      # no int64 conversion takes it
        rec.append_values((3e-3, 3, True, 4.0))          # the batch of 4: converted now
        with pytest.raises(RecordingError, match=r"row 2: tick: .*1 rows after it"):
            rec.append_values((4e-3, 4, False, 5.0))
        assert rec.n_rows == 2
        rec.append_values((4e-3, 4, False, 5.0))
    run = load(tmp_path / "r")
    assert np.asarray(run["tick"]).tolist() == [0, 1, 4]
    assert np.asarray(run["armed"]).tolist() == [False, True, False]


def test_a_table_holds_what_columns_hold():
    names = ("a", "b", "c")
    table = Table(names, capacity=4)
    cols = {n: Column(capacity=4) for n in names}
    rng = np.random.default_rng(5)
    for k in range(37):                                 # past the capacity: it grows
        row = (float(rng.normal()), k, np.float64(rng.normal()) if k % 2 else "1.25")
        table.put(row)
        for n, x in zip(names, row):
            cols[n].append(x)
    for n in names:
        assert len(table[n]) == len(cols[n]) == 37
        assert np.asarray(table[n]).tobytes() == np.asarray(cols[n]).tobytes()
        assert table[n].values.tolist() == cols[n].values.tolist()
        got = np.asarray(table[n])                      # the summary's numerics take it whole
        assert got.flags.c_contiguous and got.dtype == np.float64
        assert np.asarray(table[n], dtype=np.float32).tolist() == \
            np.asarray(cols[n], dtype=np.float32).tolist()
        with pytest.raises(ValueError):                 # strided: no view without a copy
            np.asarray(table[n], copy=False)
    big = Table(("x", "y"), capacity=2)                 # an int too large for a double
    with pytest.raises(OverflowError):
        big.put((1.0, 10 ** 400))
    assert len(big) == 0
    with pytest.raises(ValueError):
        table.put((1.0, 2.0))
    with pytest.raises(ValueError):
        table.put((1.0, 2.0, "not a number"))
    assert len(table) == 37


@pytest.mark.parametrize("before, count, capacity", [(0, 0, 4), (0, 3, 4), (2, 5, 4), (3, 40, 8)])
def test_a_tables_put_many_stores_the_rows_that_as_many_puts_store(before, count, capacity):
    # put_many is the virtual-time loop's timing rows (all zeros) stored after its ticks: it must
    # leave the table as `count` puts of the same row would, past the capacity too.
    rows = [(float(k), -0.5 * k, k / 3.0) for k in range(before)]
    one, many = Table(("a", "b", "c"), capacity=capacity), Table(("a", "b", "c"),
                                                                 capacity=capacity)
    for row in rows:
        one.put(row)
        many.put(row)
    same = (0.0, -0.0, 1.5)
    for _ in range(count):
        one.put(same)
    many.put_many(same, count)
    many.put((7.0, 8.0, 9.0))                           # and a put after it lands after them
    one.put((7.0, 8.0, 9.0))
    assert len(many) == len(one) == before + count + 1
    for n in ("a", "b", "c"):
        assert np.asarray(many[n]).tobytes() == np.asarray(one[n]).tobytes()
    with pytest.raises(ValueError):
        many.put_many((0.0, 0.0), 3)
    assert len(many) == before + count + 1


def test_a_virtual_slews_timing_has_a_zero_row_for_every_tick_it_wrote():
    # In virtual time the loop stores the timing rows after its ticks: one per tick that wrote a
    # command (the summary's tick count), all zeros, as the per-tick puts stored them.
    from labrig import config
    from labrig.control import design
    from labrig.loop import SlewLoop, SlewOptions
    from labrig.rig import build_rig

    cfg = config.load("steel-beam")
    rig = build_rig(cfg, "sim", seed=0, max_sample_age=None, realtime=False, sample_rate=1000.0)
    try:
        loop = SlewLoop(rig, design(cfg), SlewOptions(
            target=cfg.controller.slew_angle, duration=0.25, rate_hz=1000.0, realtime=False,
            record_root=None, install_signals=False))
        result = loop.run()
    finally:
        rig.release()
    assert result.exit_code == 0
    n = result.summary["loop"]["ticks"]
    assert n == 250
    for name in ("period_error", "compute", "overrun"):
        got = np.asarray(loop.timing[name])
        assert got.shape == (n,) and not np.any(got) and not np.signbit(got).any()
    # the same count as the tick series beside them (a row per tick, put as the tick ran)
    assert len(loop._rows["t_s"]) == n
