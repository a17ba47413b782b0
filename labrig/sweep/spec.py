"""The sweep file: a rig, the laws to compare, the slew, and the parameters to vary.

A sweep file is YAML read by the one strict parser (``labrig.formats.safe_yaml``) and validated
by the rig file's schema (``labrig.config.schema``: ``spec``/``build``), so a bad one is one line
naming the file, the dotted key and the value (``ConfigError``, exit 2)::

    rig: solar-panel            # a shipped rig's name, or a path (relative to the sweep file)
    target_deg: 30              # default: the rig file's controller.slew_angle
    t_f: 3.5                    # slew time, s (default: controller.slew_time)
    duration: 8.0               # run time, s (default: t_f + controller.settle_time)
    samples: 200
    seed: 1
    laws:
      - {name: design}
      - {name: paper, gains: paper}
      - {name: shaped, torque_shaping: true}
    parameters:
      - {key: beam.EI, distribution: normal, std: 0.1}               # nominal × N(1, 0.1)
      - {key: sim.backlash.gap, distribution: log-uniform, low: 0.5, high: 2.0}
      - {key: sim.drag.Cd, distribution: uniform, low: 1.0, high: 3.0, relative: false}

A law is an option set of ``labrig slew`` (``--gains``, ``--feedback``, ``--torque-shaping``,
``--time-varying``, ``--[no-]velocity-gains``, ``--terminal``). A parameter names a key of the
rig file (``sim.`` keys included, with their defaults where the file leaves them out) whose value
is a number or a list of numbers. ``relative: true`` (the default) draws a factor of the nominal
value, ``relative: false`` the value itself. normal (``mean``, default 1 relative / the nominal
absolute; ``std``), uniform and log-uniform (``low`` < ``high``; log-uniform > 0) draw each entry
of a list independently (a gauge's c_s error is its own); choice (``values``) and grid
(``values``) take one value for every entry. Grid parameters walk their full factorial: sample i
takes the first grid's ``values[i mod n1]``, the second's ``values[(i div n1) mod n2]``, …

What the gains meet: each run's law is designed on the nominal rig file (with the sweep's t_f and
the law's terminal), and the simulated rig it slews is built from the drawn one — the gains are
the lab's, the rig is not the model. The drawn rig is validated as a rig file is; a draw it
refuses (a negative EI from a wide normal) is a row with that error, not a failed sweep.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from labrig.config.schema import build, spec, to_dict
from labrig.errors import ConfigError
from labrig.formats import safe_yaml

__all__ = ["DISTRIBUTIONS", "Law", "Parameter", "Sweep", "load", "loads"]

DISTRIBUTIONS = ("normal", "uniform", "log-uniform", "choice", "grid")
MAX_SAMPLES = 100_000     # rows of one sweep (× laws): far above a lab's, far below a full disk
MAX_LAWS, MAX_PARAMETERS, MAX_VALUES = 16, 32, 256
MAX_RUN_S = 3600.0        # as labrig slew's --duration
# A law's name names its rows' files (DIR/rows/s000001-NAME.parquet): a short plain word.
_LAW_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,39}$")
# The fields each distribution reads; any other one given is refused (a typo, or a misreading).
_FIELDS = {"normal": ("mean", "std"), "uniform": ("low", "high"),
           "log-uniform": ("low", "high"), "choice": ("values",), "grid": ("values",)}


@dataclass(frozen=True, kw_only=True)
class Law:
    """One law of the comparison: the options of ``labrig slew`` that choose it."""

    name: str = spec(max_len=40, doc="the law's name in the rows and the summary")
    gains: str = spec("design", choices=("design", "table2", "paper", "paper-critical"),
                      doc="as labrig slew's --gains (labrig.config.GAINS_CHOICES)")
    feedback: str | None = spec(None, choices=("angle", "angle+root", "all"),
                                doc="default: the rig file's controller.feedback")
    torque_shaping: bool = spec(False, doc="the command as a first-order state (Fig. 7)")
    time_varying: bool = spec(False, doc="the time-varying terms of Eqs. 40-41")
    velocity_gains: bool | None = spec(None, doc="default: the rig file's "
                                                 "controller.velocity_gains")
    terminal: str | None = spec(None, choices=("angle", "all"),
                                doc="Eq. 30's H: the angle only or angle and every strain "
                                    "(default: the rig file's controller.H)")

    def validate(self, src: str, prefix: str) -> None:
        if not _LAW_NAME.match(self.name):
            raise ConfigError(src, f"{prefix}.name", "must be 1-40 letters, digits and _.+- "
                              "starting with a letter or digit (it names the rows' files)",
                              self.name)


@dataclass(frozen=True, kw_only=True)
class Parameter:
    """One varied key of the rig file and its distribution."""

    key: str = spec(max_len=120, doc="a dotted rig-file key: beam.EI, sim.backlash.gap, ...")
    distribution: str = spec(choices=DISTRIBUTIONS)
    relative: bool = spec(True, doc="draw a factor of the nominal value (false: the value)")
    mean: float | None = spec(None, lo=-1e12, hi=1e12)
    std: float | None = spec(None, check="positive", hi=1e12)
    low: float | None = spec(None, lo=-1e12, hi=1e12)
    high: float | None = spec(None, lo=-1e12, hi=1e12)
    values: list[float] = spec([], lo=-1e12, hi=1e12, max_len=MAX_VALUES)

    def validate(self, src: str, prefix: str) -> None:
        wanted = _FIELDS[self.distribution]
        for name in ("mean", "std", "low", "high", "values"):
            given = getattr(self, name)
            if name not in wanted and given not in (None, []):
                raise ConfigError(src, f"{prefix}.{name}",
                                  f"has no meaning for distribution {self.distribution} (it "
                                  f"takes {', '.join(wanted)})", given)
        need = [n for n in wanted if n != "mean" and getattr(self, n) in (None, [])]
        if need:
            raise ConfigError(src, f"{prefix}.{need[0]}",
                              f"is missing (distribution {self.distribution} needs it)",
                              show_value=False)
        if self.distribution in ("uniform", "log-uniform"):
            assert self.low is not None and self.high is not None
            if not self.low < self.high:
                raise ConfigError(src, f"{prefix}.high",
                                  f"must be greater than low ({self.low:g})", self.high)
            if self.distribution == "log-uniform" and not self.low > 0:
                raise ConfigError(src, f"{prefix}.low", "must be > 0 (log-uniform)", self.low)


@dataclass(frozen=True, kw_only=True)
class SweepFile:
    """The sweep file's keys, as written."""

    rig: str = spec(max_len=1024, doc="a shipped rig's name or a path (relative to the file)")
    laws: list[Law] = spec(min_len=1, max_len=MAX_LAWS)
    parameters: list[Parameter] = spec([], max_len=MAX_PARAMETERS)
    samples: int = spec(check="positive", hi=MAX_SAMPLES, doc="samples of the parameters")
    seed: int = spec(0, check="nonneg", hi=2**63 - 1,
                     doc="the sweep's seed: each sample's draws and rig seed derive from it")
    target_deg: float | None = spec(None, lo=-360.0, hi=360.0,
                                    doc="target hub angle, deg (default: the rig file's)")
    t_f: float | None = spec(None, check="positive", hi=60.0, doc="slew time t_f, s")
    duration: float | None = spec(None, check="positive", hi=MAX_RUN_S, doc="run time, s")
    rate_hz: float = spec(1000.0, check="positive", lo=10.0, hi=10_000.0, doc="loop rate, Hz")

    def validate(self, src: str, prefix: str) -> None:
        names = [law.name for law in self.laws]
        for i, name in enumerate(names):
            if name in names[:i]:
                raise ConfigError(src, f"laws[{i}].name", "must differ from every other law's",
                                  name)
        keys = [p.key for p in self.parameters]
        for i, key in enumerate(keys):
            if key in keys[:i]:
                raise ConfigError(src, f"parameters[{i}].key", "is varied twice", key)


@dataclass(frozen=True)
class Column:
    """One drawn value's column: ``beam.EI``, or ``sim.true_c_s[1]`` for a list's entry."""

    name: str
    param: int          # index into Sweep.parameters
    entry: int | None   # the list entry, or None for a scalar


@dataclass(frozen=True)
class Sweep:
    """A validated sweep: the file's keys, the rig file's parsed data (so a remote worker needs no
    file of ours), the nominal values of the varied keys, and the rows' parameter columns."""

    file: SweepFile
    src: str
    rig_data: dict
    rig_src: str
    nominal: tuple           # per parameter: a float or a list of floats
    columns: tuple[Column, ...] = field(default=())

    @property
    def laws(self) -> list[Law]:
        return self.file.laws

    @property
    def parameters(self) -> list[Parameter]:
        return self.file.parameters

    def keys(self) -> list[tuple[int, str]]:
        """Every run's key, (sample, law name), in the order the runner submits them."""
        return [(i, law.name) for i in range(self.file.samples) for law in self.laws]

    def fingerprint(self) -> str:
        """What the rows depend on: the sweep's keys and the rig file's data (a resumed sweep must
        be the same sweep)."""
        text = json.dumps({"sweep": to_dict(self.file), "rig": self.rig_data}, sort_keys=True,
                          default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def nominal_config(self) -> Any:
        """The nominal rig file, validated (a RigConfig)."""
        from labrig.config import from_data

        return from_data(self.rig_data, self.rig_src)


def load(path: str | Path) -> Sweep:
    """A sweep file by path → Sweep; ConfigError (one line, exit 2) on any problem, the rig file's
    included."""
    path = Path(path)
    src = str(path)
    try:
        exists = path.exists()
    except OSError:
        exists = False
    if not exists:
        raise ConfigError(src, "", "no such sweep file", show_value=False)
    return loads(safe_yaml.read_text(path, src), src, base=path.parent)


def loads(text: str, src: str = "<string>", *, base: Path | None = None) -> Sweep:
    """A sweep file's text → Sweep (``base``: the directory a relative rig path is taken from)."""
    from labrig import config

    data = safe_yaml.parse(text, src)
    if data is None:
        raise ConfigError(src, "", "is empty", show_value=False)
    file = build(SweepFile, data, "", src)
    rig_path = config.resolve(file.rig)
    if rig_path.parent != config.RIGS_DIR and not rig_path.is_absolute() and base is not None:
        rig_path = base / rig_path
    cfg = config.load(rig_path)                  # the rig file's own one line if it is bad
    rig_data = safe_yaml.parse(safe_yaml.read_text(rig_path, cfg.source), cfg.source)
    _check_slew(file, cfg, src)
    nominal = tuple(_nominal(cfg, rig_data, p, f"parameters[{i}]", src)
                    for i, p in enumerate(file.parameters))
    columns = []
    for i, (p, value) in enumerate(zip(file.parameters, nominal)):
        if isinstance(value, list):
            columns += [Column(f"{p.key}[{k}]", i, k) for k in range(len(value))]
        else:
            columns.append(Column(p.key, i, None))
    return Sweep(file=file, src=src, rig_data=rig_data, rig_src=cfg.source, nominal=nominal,
                 columns=tuple(columns))


def _check_slew(file: SweepFile, cfg: Any, src: str) -> None:
    """The slew's keys against the nominal rig, as ``labrig slew`` checks its options."""
    ctl, lim = cfg.controller, cfg.limits
    if file.t_f is not None and not file.t_f > ctl.terminal_freeze:
        raise ConfigError(src, "t_f", f"must be longer than the rig's controller.terminal_freeze "
                          f"({ctl.terminal_freeze:g} s)", file.t_f)
    if file.target_deg is not None:
        target = math.radians(file.target_deg)
        if not lim.soft_angle[0] <= target <= lim.soft_angle[1]:
            lo, hi = (math.degrees(a) for a in lim.soft_angle)
            raise ConfigError(src, "target_deg", f"must lie within the rig's limits.soft_angle "
                              f"[{lo:.4g}, {hi:.4g}] deg", file.target_deg)


_MISSING = object()


def _lookup(obj: Any, parts: list[str]) -> Any:
    for part in parts:
        if isinstance(obj, dict):
            obj = obj.get(part, _MISSING)
        elif dataclasses.is_dataclass(obj) and part in {f.name for f in dataclasses.fields(obj)}:
            obj = getattr(obj, part)
        else:
            return _MISSING
        if obj is _MISSING:
            return _MISSING
    return obj


def _nominal(cfg: Any, rig_data: dict, p: Parameter, where: str, src: str) -> Any:
    """The nominal value of a varied key: the rig file's, else its section's default (the
    validated RigConfig, and the ``sim:`` section's SimConfig); a number or a list of numbers."""
    from labrig.config.sim import sim_config

    parts = p.key.split(".")
    if parts[0] == "sim":
        value = _lookup(sim_config(cfg), parts[1:])
    elif parts[0] in ("source", "name", "description"):
        value = _MISSING
    else:
        value = _lookup(cfg, parts)
    if value is _MISSING:
        raise ConfigError(src, f"{where}.key", f"is not a key of the rig file ({cfg.source})",
                          p.key)
    if value is None:        # sim.true_c_s left out: its length and meaning are the rig's
        raise ConfigError(src, f"{where}.key", f"has no value in the rig file ({cfg.source}): "
                          "give it there to vary it", p.key)
    numbers = value if isinstance(value, list) else [value]
    if not numbers or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                              for v in numbers):
        raise ConfigError(src, f"{where}.key", "must name a number or a list of numbers of the "
                          "rig file", p.key)
    if isinstance(value, list):
        return [float(v) for v in value]
    return float(value)
