"""Assembling the stack from a rig file: backend DAQ + signal chain + sensors + actuator + switches.

:func:`build_rig` is the one way the CLI and the tests assemble a rig, so a test that
needs the whole stack runs exactly what the CLI runs. The :class:`Rig` it returns owns:

* ``daq``        the backend (``drivers.daq.DAQ``), built by its module of ``labrig.backends``
                 (the registry: ``sim``, the simulated rig in this process; ``emulator``, the
                 simulated rig as a device in its own process behind a pty, driven by the serial
                 backend; ``serial``, a labrig I/O device on a serial port, ``port=``)
* ``pot``        :class:`drivers.PotBridge` on the pot's channel: c_p·machine_unit V/rad at the ADC
                 (c_p = 0.17 MU/rad → 1.7 V/rad after the ×pot_gain amplifier), nulled at 0
* ``gauges``     one :class:`drivers.StrainBridge` per gauge: strain_gain·c_s V/strain at the ADC
* ``amplifier``  :class:`drivers.MotorAmplifier`: armature volts = DAC volts × motor_gain, clamped
                 to ±limits.motor_voltage, gated by enable and brake release (cfg.wiring bits)
* ``limits``     the low and high :class:`drivers.LimitSwitch` (cfg.wiring bits, level, debounce)

The sensors start from the rig file's *nominal* constants and zero offsets; calibration replaces
them (``rig.pot = rig.pot.with_null(...)``, ``rig.gauges[k] = bridge.zeroed(...)``).

Safety: a Rig is a context manager whose exit always passes through :meth:`Rig.safe` (0 V,
amplifier disabled, brake engaged, written to the device) before the DAQ is closed — on normal
exit, on any exception and on Ctrl-C. Enabling the amplifier is an explicit :meth:`Rig.enable`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from drivers.amplifier import AmplifierConfig, AmpOutput, MotorAmplifier
from drivers.chain import AnalogChannel
from drivers.daq import DAQ, Sample, SampleCheck
from drivers.faults import DAQFault, Disconnected
from drivers.sensors import PotBridge, StrainBridge
from drivers.switches import LimitSwitch, LimitSwitchConfig
from labrig import backends
from labrig import config as _config
from labrig.config import RigConfig
from labrig.errors import BadInput


@dataclass(frozen=True, init=False)
class Reading:
    """One sample in engineering units.

    t, seq: the sample's timestamp (DAQ timebase) and sequence number · theta: hub angle, rad ·
    strains: surface strain per gauge (dimensionless) · limit_low, limit_high: switch tripped
    (debounced, latched)
    """

    t: float
    seq: int
    theta: float
    strains: np.ndarray
    limit_low: bool
    limit_high: bool

    # Written out (as drivers.daq.Sample's): one per tick, the fields stored straight into the
    # instance dict, which is what the generated frozen __init__ does through object.__setattr__.
    def __init__(self, t: float, seq: int, theta: float, strains: np.ndarray, limit_low: bool,
                 limit_high: bool) -> None:
        d = self.__dict__
        d["t"] = t
        d["seq"] = seq
        d["theta"] = theta
        d["strains"] = strains
        d["limit_low"] = limit_low
        d["limit_high"] = limit_high

    @property
    def limits(self) -> tuple[bool, bool]:
        return (self.limit_low, self.limit_high)


class Rig:
    """A rig's driver stack. Build it with :func:`build_rig`."""

    def __init__(self, cfg: RigConfig, daq: DAQ, *, pot: PotBridge, gauges: list[StrainBridge],
                 amplifier: MotorAmplifier, limit_low: LimitSwitch, limit_high: LimitSwitch,
                 motor_channel: int = 0, sim: Any = None, backend: str = "sim",
                 device: Any = None) -> None:
        self.cfg = cfg
        self.daq = daq
        self.pot = pot
        self.gauges = list(gauges)
        self.amplifier = amplifier
        self.limit_low = limit_low
        self.limit_high = limit_high
        self.motor_channel = motor_channel
        self.sim = sim              # the RigSim of the in-process simulated rig, else None
        self.backend = backend
        self.simulated = backends.is_simulated(backend)   # may arm on nominal constants
        self._device = device       # what the backend runs besides the DAQ (the emulator's process)
        self._other_do = 0          # digital outputs not owned by the amplifier (none yet)
        self.exit_errors: list[BaseException] = []
        self._plan: tuple | None = None   # read_tick's sensor constants (the sensors they are of)
        self._n_ao_of: tuple[Any, int] = (None, 0)       # (the DAQ, its n_ao)

    # ---- lifetime ---------------------------------------------------------------------------

    @property
    def limits(self) -> tuple[LimitSwitch, LimitSwitch]:
        return (self.limit_low, self.limit_high)

    @property
    def is_open(self) -> bool:
        return self.daq.is_open

    def open(self) -> Rig:
        """Open the DAQ (outputs 0 V, digital outputs low) with the amplifier disabled and braked.

        On a backend that takes a port (serial), a port that cannot be opened or where nothing
        answers is the environment, not a fault of a run: BadInput (one line, exit 2), the same
        from every command."""
        self.amplifier.disable(engage_brake=True)
        try:
            self.daq.open()
        except Disconnected as exc:
            if not backends.connects(self.backend):
                raise
            raise _no_device(exc) from None
        return self

    def identify(self) -> Any:
        """The device's INFO (``drivers.serial.frames.DeviceInfo``) checked against the rig file —
        the rig it serves, its channels, watchdog and clock — without opening the rig (the device
        is left stopped: 0 V, outputs low); None for a backend that has no device to ask (the
        in-process sim). A port where nothing answers is BadInput, as at :meth:`open`; a device
        that is not what the rig file says raises ``LinkProtocol``."""
        ask = getattr(self.daq, "identify", None)
        if ask is None:
            return None
        try:
            return ask()
        except Disconnected as exc:
            if not backends.connects(self.backend):
                raise
            raise _no_device(exc) from None

    def close(self) -> None:
        """:meth:`safe`, then close the DAQ (even if safe could not reach the device)."""
        try:
            if self.daq.is_open:
                self.safe()
        finally:
            self.daq.close()

    def release(self) -> None:
        """End what the backend started besides the DAQ (the emulator's process). Idempotent."""
        device, self._device = self._device, None
        if device is not None:
            device.close()

    def __enter__(self) -> Rig:
        if not self.daq.is_open:
            self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        # Always through safe; never mask the body's exception with a failure to reach the device
        # (that one is kept in exit_errors and noted on the body's exception).
        errors: list[BaseException] = []
        try:
            if self.daq.is_open:
                self.safe()
        except (DAQFault, OSError) as e:
            errors.append(e)
        try:
            self.daq.close()
        except (DAQFault, OSError) as e:
            errors.append(e)
        self.exit_errors = errors
        if errors:
            if exc is None:
                raise errors[0]
            if hasattr(exc, "add_note"):
                exc.add_note(f"while making the rig safe: {errors[0]}")

    # ---- I/O ----------------------------------------------------------------------------------

    def now(self) -> float:
        """The DAQ's timebase (the sim's virtual clock, or the monotonic clock)."""
        return self.daq.now()

    @property
    def period(self) -> float:
        """Sample period, s (from the DAQ's sample clock)."""
        hz = self.daq.sample_clock_hz
        return 1.0 / hz if hz else 1e-3

    def read(self, timeout: float | None = None) -> Sample:
        """The next validated sample (typed DAQ faults: StaleSample, DroppedSamples, DeviceFault,
        Disconnected, ReadTimeout). ``timeout`` defaults to 10 sample periods (at least 0.1 s)."""
        return self.daq.read(max(0.1, 10 * self.period) if timeout is None else timeout)

    def read_engineering(self, sample: Sample, *, check_limits: bool = True) -> Reading:
        """θ (pot), strains (gauges) and the limit switches from one sample.

        Both switches are updated (debounce, latch) first; then, with ``check_limits``, a tripped
        switch raises LimitSwitchTripped. A railed channel raises SensorRail / OpenBridge.
        """
        theta, strains, low_tripped, high_tripped = self.read_tick(sample, check_limits)
        return Reading(sample.t, sample.seq, theta, np.array(strains), low_tripped, high_tripped)

    def read_tick(self, sample: Sample,
                  check_limits: bool = True) -> tuple[float, list[float], bool, bool]:
        """:meth:`read_engineering` as the loop's tick takes it, without building a Reading:
        (θ, the strains as a list of floats, limit_low tripped, limit_high tripped). The same
        updates, checks and faults, in the same order.

        The sensors' conversions (Eqs. 21, 24) are made on the sample's volts with each sensor's
        precomputed constants (``PotBridge.read``'s and ``StrainBridge.read``'s fast path, the
        same IEEE operations in the same order: :func:`_converter`, compiled when
        ``drivers._sample`` is in use, see :func:`_tick_converter`); a reading at a rail, or a
        sensor without those constants, goes through the sensor's own ``read``, which raises."""
        di = sample.di
        low, high = self.limit_low, self.limit_high
        low_tripped = low.update(di)    # update returns tripped (check() below leaves it so)
        high_tripped = high.update(di)
        if check_limits:
            if low_tripped:
                low.check(di)           # raises (already tripped: no extra debounce count)
            if high_tripped:
                high.check(di)
        plan = self._plan
        pot, gauges = self.pot, self.gauges
        # The conversion is the sensors' own: rebuilt whenever one was replaced (calibration,
        # bias removal: rig.pot = …, rig.gauges[k] = …).
        if plan is None or plan[0] is not pot or plan[1] != gauges:
            plan = self._plan = (pot, list(gauges), _tick_converter(pot, gauges))
        convert = plan[2]
        if convert is not None and type(sample) is Sample:
            got = convert(sample.ai)
            if got is not None:
                return got[0], got[1], low_tripped, high_tripped
        # A reading at a rail (or what the converter does not take): each sensor's own read,
        # which raises SensorRail / OpenBridge.
        return pot.read(sample), [g.read(sample) for g in gauges], low_tripped, high_tripped

    def _write(self, dac_v: float, do: int) -> None:
        # A list, not an array: DAQ.write makes its one float64 copy of it either way.
        daq = self.daq
        if self._n_ao_of[0] is not daq:          # n_ao once per DAQ, not a property call a tick
            self._n_ao_of = (daq, daq.n_ao)
        n, ch = self._n_ao_of[1], self.motor_channel
        if n == 1 and ch == 0:
            ao: Any = [dac_v]
        elif type(ch) is int and -n <= ch < n:
            ao = [0.0] * n
            ao[ch] = dac_v
        else:                           # numpy's indexing decides (and raises as before)
            ao = np.zeros(n)
            ao[ch] = dac_v
        daq.write(ao, do)

    def command(self, armature_volts: float) -> AmpOutput:
        """Ask for e_a (armature volts): clamped, gated by enable/brake, written to the device.
        Write every tick, zeros included: the write is the device watchdog's keep-alive."""
        dac_v, _, do = self.amplifier.output(armature_volts, self._other_do)
        self._write(dac_v, do)
        return self.amplifier.last

    def command_volts(self, armature_volts: float) -> tuple[float, float]:
        """:meth:`command` as the loop's tick takes it, without building the AmpOutput: the same
        clamp, gate and write; returns (armature_v, dac_v)."""
        dac_v, armature_v, do = self.amplifier.output(armature_volts, self._other_do)
        self._write(dac_v, do)
        return armature_v, dac_v

    def enable(self) -> None:
        """Enable the amplifier and release the brake (writes 0 V). Arming is the caller's decision,
        after its preflight checks."""
        self.amplifier.enable(release_brake=True)
        self.command(0.0)

    def safe(self) -> None:
        """0 V, amplifier disabled, brake engaged — written to the device."""
        self.amplifier.disable(engage_brake=True)
        self._write(0.0, self.amplifier.merge_do(self._other_do))


def _converter(pot: Any, gauges: list[Any]) -> Any:
    """θ and the strains from a sample's converter volts (``ai``, its float64 array), as
    straight-line code over the sensors' constants: ``PotBridge.read``'s and
    ``StrainBridge.read``'s fast path (Eqs. 21, 24 inverted, each reading checked clear of its
    rails) with every loop, index and tuple of theirs resolved once and each constant a literal
    (``repr`` of a float reads back as the same double) — the same IEEE operations, in the same
    order, on the same doubles (one ``ai.tolist()``). Returns (θ, [strains]) or None when a
    reading is at a rail or ai has too few volts (the sensors' own reads then raise). None instead
    of a converter when a sensor has no such constants (a subclass, a channel without an index).

    The converter's ``consts`` are the constants as it embedded them, per channel (the pot
    first): (index, rail_v, lsb_v | None, q_lo | None, q_hi | None, offset_v, theta_null, c_p) and
    (index, rail_v, lsb_v | None, q_lo | None, q_hi | None, offset_v, c_s_adc): what its compiled
    twin (``drivers._sample.Converter``) is built from."""
    consts: list[Any] = [getattr(x, "_read_consts", None) for x in (pot, *gauges)]
    if any(k is None for k in consts):
        return None

    def num(x: Any) -> float:
        x = float(x)
        if not math.isfinite(x) or float(repr(x)) != x:
            raise ValueError(x)
        return x

    try:
        chans = [(int(k[0]), num(k[1]),
                  *((None, None, None) if k[2] is None else (num(k[2]), num(k[3]), num(k[4]))),
                  num(k[5]), *((num(k[6]), num(k[7])) if j == 0 else (num(k[6]),)))
                 for j, k in enumerate(consts)]
    except ValueError:               # a constant that is no finite float: the sensors' reads
        return None

    def lit(x: float | None) -> str:
        return f"({x!r})"

    n_ai = 1 + max(c[0] for c in chans)
    body = ["    ai = a.tolist()", f"    if len(ai) < {n_ai}:", "        return None"]
    for j, c in enumerate(chans):
        index, rail_v, lsb, q_lo, q_hi, offset_v = c[:6]
        cond = f"-{lit(rail_v)} < v < {lit(rail_v)}"
        if lsb is not None:
            cond += f" and {lit(q_lo)} < v / {lit(lsb)} <= {lit(q_hi)}"
        body += [f"    v = ai[{index}]", f"    if not ({cond}):", "        return None"]
        if j == 0:                   # the pot: theta_null + (v − offset_v) / c_p
            body.append(f"    theta = {lit(c[6])} + (v - {lit(offset_v)}) / {lit(c[7])}")
        else:                        # a gauge: (v − offset_v) / c_s_adc
            body.append(f"    s{j} = (v - {lit(offset_v)}) / {lit(c[6])}")
    strains = ", ".join(f"s{j}" for j in range(1, len(chans)))
    body.append(f"    return theta, [{strains}]")
    ns: dict[str, Any] = {}
    exec("def convert(a):\n" + "\n".join(body), ns)  # noqa: S102 - our own constants only
    convert = ns["convert"]
    convert.consts = tuple(chans)
    return convert


_converter_state: tuple[Any, str] | None = None


class _Consts:
    """A sensor as :func:`_converter` sees one: its ``_read_consts`` (the compiled twin's check)."""

    def __init__(self, *consts: Any) -> None:
        self._read_consts = consts


def _converter_check(kernel: Any) -> str | None:
    """The compiled converter against the generated one on deterministic volts: a pot and three
    gauges, quantized and not, on channels out of order; 120 readings each, inside the rails and,
    every other one, at a rail or a code limit exactly or one double either side of it; read-only
    views and rows of a block; a float32 ai and a short one. None if (θ, [strains]) bit for bit,
    or None, wherever the generated code gives it; else what differed."""
    lsb = 20.0 / 4096
    q_lo, q_hi = -2048 + 0.5, 2047 - 0.5
    pot = _Consts(0, 10.0, lsb, q_lo, q_hi, 0.0123, 0.25, 1.7)    # its code limits inside its rails
    sensors = [pot, _Consts(1, 9.5, lsb, q_lo, q_hi, -0.031, 0.0291),
               _Consts(3, 9.9, None, 0.0, 0.0, 0.004, -0.0173),
               _Consts(2, 10.0, lsb, q_lo, q_hi, 0.0, 6.5e-3)]
    edges = np.array([10.0, 9.5, 9.9, q_lo * lsb, q_hi * lsb])
    edges = np.concatenate([edges, np.negative(edges)])
    edges = np.concatenate([edges, np.nextafter(edges, np.inf), np.nextafter(edges, -np.inf)])
    rows = 9.0 * np.sin(np.arange(480.0).reshape(120, 4) * 1.37 + 0.2)   # inside the rails
    for k in range(1, 120, 2):               # each edge on the pot, then on a gauge
        rows[k, 0 if k < 60 else 1 + (k // 2) % 3] = edges[(k // 2) % len(edges)]
    arrays = [np.frombuffer(r.tobytes()) if k % 4 == 1 else r for k, r in enumerate(rows)]

    def flat(outs: list) -> bytes:
        return np.array([[o[0], *o[1]] for o in outs if o is not None]).tobytes()

    twin = _converter(sensors[0], sensors[1:])
    compiled = kernel.Converter(twin, twin.consts)
    want = [twin(ai) for ai in arrays]
    got = [compiled(ai) for ai in arrays]
    if ([w is None for w in want] != [g is None for g in got] or flat(want) != flat(got)
            or any(type(g) is not tuple or type(g[1]) is not list or len(g[1]) != 3
                   for g in got if g is not None)):
        return "the compiled converter differs from the generated one"
    if compiled(np.zeros(4, dtype=np.float32)) != twin(np.zeros(4, dtype=np.float32)):
        return "the compiled converter does not hand a float32 ai to the generated one"
    if compiled(np.zeros(3)) is not None:
        return "the compiled converter reads beyond a short ai"
    return None


def _load_converter_kernel() -> tuple[Any, str]:
    from drivers.sample import compiled, kernel_status
    kernel = compiled()
    if kernel is None:
        return None, kernel_status()
    probes = [np.frombuffer(np.arange(5.0).tobytes()), np.arange(3.0), np.zeros(1)]
    if not kernel.layout(np.ndarray, np.dtype(np.float64), probes):
        return None, "python (numpy's array head is not the layout drivers._sample reads)"
    bad = _converter_check(kernel)
    if bad is not None:
        return None, f"python ({bad})"
    return kernel, kernel_status()


def _converter_kernel() -> tuple[Any, str]:
    """(drivers._sample if read_tick's conversion uses it, else None; why), chosen once a
    process."""
    global _converter_state
    if _converter_state is None:
        _converter_state = _load_converter_kernel()
    return _converter_state


def converter_status() -> str:
    """Which converter :meth:`Rig.read_tick` uses in this process, and why: ``compiled (...)``
    (drivers/_sample.c's ``Converter``, checked once a process against :func:`_converter`'s
    generated code) or ``python (...)`` (the generated code; ``LABRIG_DRIVERS_KERNEL=python``
    forces it)."""
    return _converter_kernel()[1]


def _tick_converter(pot: Any, gauges: list[Any]) -> Any:
    """:func:`_converter`'s generated code, or its compiled twin when that is in use (and takes
    its constants): ``convert(ai) -> (θ, [strains]) | None`` either way. None when the sensors
    have no constants to convert with."""
    twin = _converter(pot, gauges)
    kernel = _converter_kernel()[0]
    if twin is None or kernel is None:
        return twin
    try:
        return kernel.Converter(twin, twin.consts)
    except ValueError:          # what plain C would not compute as the generated code does
        return twin


def _no_device(exc: Disconnected) -> BadInput:
    """A link that cannot be opened, or where nothing answers, as bad environment (one line). (A
    device that is not the rig file's is ``LinkProtocol``: exit 2 as well, by its interlock.)"""
    text = " ".join(str(exc).split())
    return BadInput(text if len(text) <= 300 else text[:297] + "...")


def _channel(name: str, cfg: RigConfig, gain: float, index: int) -> AnalogChannel:
    chain = cfg.signal_chain
    return AnalogChannel(name=name, range_v=chain.adc_range, bits=chain.adc_bits, gain=gain,
                         offset_v=0.0, mu_volts=chain.machine_unit, index=index)


def build_rig(cfg: RigConfig | str | Path, backend: str = "sim", *, seed: int | None = None,
              realtime: bool = False, sim_options: Any = None, max_sample_age: float | None = None,
              sample_rate: float | None = None, port: str | None = None,
              options: Mapping[str, Any] | None = None,
              device_cpus: set[int] | None = None, device_spin_s: float | None = None,
              device_fixture: bool = False) -> Rig:
    """The Rig of a rig file (a RigConfig, a shipped rig's name or a path).

    backend:        a name of the registry (``labrig.backends``): "sim" (the simulated rig, in this
                    process), "emulator" (the simulated rig in its own process, real time only,
                    through the serial backend) or "serial" (``port``)
    seed:           overrides ``sim.seed`` (simulated backends)
    realtime:       pace the sim by the monotonic clock instead of virtual time ("sim")
    sim_options:    a ``sim:`` mapping / SimConfig replacing the rig file's section (tests)
    max_sample_age: reject samples older than this at read time (StaleSample), s; None = off
    sample_rate:    the device's sample clock, Hz (the loop's rate): set on a simulated rig,
                    required of a serial device's INFO; None = the rig file's ``sim.sample_rate``
                    (simulated) or whatever the device says (serial)
    port:           the serial port ("serial"); the same as ``options={"port": port}``
    options:        the backend's options by dest (``labrig.backends.OPTIONS``: what it takes)
    device_cpus:    the CPUs the emulator's process may use ("emulator"; see
                    ``labrig.sim.emulator.placement``); None = any
    device_spin_s:  how long the emulator spins before each sample instant (None: its default)
    device_fixture: the emulator ready for FIXTURE frames (a calibration over its link)
    """
    entry = backends.get(backend)        # BadInput naming the available ones
    if not isinstance(cfg, RigConfig):
        cfg = _config.load(cfg)
    request = backends.Request(SampleCheck(f"{backend} rig", max_age_s=max_sample_age), seed=seed,
                               realtime=realtime, sim_options=sim_options,
                               sample_rate=None if sample_rate is None else float(sample_rate),
                               options={"port": port, **(options or {})},
                               device_cpus=device_cpus, device_spin_s=device_spin_s,
                               device_fixture=device_fixture)
    parts = backends.load(entry.name).build(cfg, request)
    chain, w = cfg.signal_chain, cfg.wiring
    pot = PotBridge.from_adc_cp(channel=_channel("pot", cfg, chain.pot_gain, w.pot_channel),
                                c_p=chain.c_p * chain.machine_unit)
    names = cfg.beam.names
    gauges = [StrainBridge(channel=_channel(f"strain gauge {k + 1} ({names[k]})", cfg,
                                            chain.strain_gain, ch), c_s=chain.c_s[k])
              for k, ch in enumerate(w.strain_channels)]
    amp = MotorAmplifier(AmplifierConfig(stage_gain=chain.motor_gain,
                                         v_max=cfg.limits.motor_voltage, enable_bit=w.enable_bit,
                                         brake_bit=w.brake_bit, dac_range_v=chain.dac_range,
                                         mu_volts=chain.machine_unit))
    low, high = (LimitSwitch(LimitSwitchConfig(name=f"{side} limit", bit=bit,
                                               active_high=w.limit_active_high,
                                               debounce=w.limit_debounce))
                 for side, bit in (("low", w.limit_low_bit), ("high", w.limit_high_bit)))
    return Rig(cfg, parts.daq, pot=pot, gauges=gauges, amplifier=amp, limit_low=low,
               limit_high=high, motor_channel=w.motor_channel, sim=parts.sim, backend=backend,
               device=parts.device)
