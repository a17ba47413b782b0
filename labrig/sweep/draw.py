"""One sample's parameters, from the sweep's seed and the sample's index alone.

Each draw comes from its own generator, ``numpy.random.SeedSequence(seed, spawn_key=(sample,
parameter))`` — the child that ``SeedSequence(seed).spawn`` would give, reached directly — so a
sample's values depend on neither the order the runs are made in nor the machine that makes them:
the same file gives the same rows serially, on local workers or on a remote cluster. The
simulated rig's own seed (its noise and drift) is the sample's child ``(sample, "rig")``, the
same for every law of a sample (the laws are compared on the same noise).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from labrig.sweep.spec import Parameter, Sweep

__all__ = ["Draw", "draw", "drawn_data"]

# The rig seed's spawn key, past any parameter's index (parameters are at most a few dozen).
_RIG_SEED_KEY = 2**32 - 1


@dataclass(frozen=True)
class Draw:
    """One sample's draws: the row's columns (name → value), the rig-file values they set (dotted
    key → number or list) and the simulated rig's seed."""

    sample: int
    columns: dict[str, float]
    overrides: dict[str, Any]
    rig_seed: int


def _rng(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def _grid_index(sweep: Sweep, sample: int, param: int) -> int:
    """The grid value of ``param`` at ``sample``: the grids' full factorial, in mixed radix, the
    first grid varying fastest."""
    stride = 1
    for i, p in enumerate(sweep.parameters):
        if p.distribution != "grid":
            continue
        n = len(p.values)
        if i == param:
            return (sample // stride) % n
        stride *= n
    raise AssertionError("not a grid parameter")   # pragma: no cover - called for grids only


def _factor(p: Parameter, rng: np.random.Generator, base: np.ndarray,
            grid: int | None) -> np.ndarray:
    """One draw per entry of ``base`` (a factor when relative, else the value): an absolute
    normal without a mean is centred on each entry's nominal value."""
    n = base.size
    if p.distribution == "normal":
        assert p.std is not None
        mean = p.mean if p.mean is not None else (1.0 if p.relative else base)
        return rng.normal(mean, p.std, n)
    if p.distribution == "uniform":
        return rng.uniform(p.low, p.high, n)
    if p.distribution == "log-uniform":
        assert p.low is not None and p.high is not None
        return np.exp(rng.uniform(math.log(p.low), math.log(p.high), n))
    if p.distribution == "choice":
        return np.full(n, p.values[int(rng.integers(len(p.values)))])
    assert grid is not None
    return np.full(n, p.values[grid])


def draw(sweep: Sweep, sample: int) -> Draw:
    """Sample ``sample``'s parameter values (normal, uniform and log-uniform: each entry of a
    list drawn on its own; choice and grid: one value for every entry)."""
    seed = sweep.file.seed
    columns: dict[str, float] = {}
    overrides: dict[str, Any] = {}
    for i, (p, nominal) in enumerate(zip(sweep.parameters, sweep.nominal)):
        base = np.asarray(nominal if isinstance(nominal, list) else [nominal], dtype=float)
        grid = _grid_index(sweep, sample, i) if p.distribution == "grid" else None
        x = _factor(p, _rng(seed, sample, i), base, grid)
        values = base * x if p.relative else x
        floats = [float(v) for v in values]
        if isinstance(nominal, list):
            overrides[p.key] = floats
            columns.update({f"{p.key}[{k}]": v for k, v in enumerate(floats)})
        else:
            overrides[p.key] = floats[0]
            columns[p.key] = floats[0]
    rig_seed = int(np.random.SeedSequence(seed, spawn_key=(sample, _RIG_SEED_KEY))
                   .generate_state(1, dtype=np.uint32)[0])
    return Draw(sample=sample, columns=columns, overrides=overrides, rig_seed=rig_seed)


def drawn_data(rig_data: dict, overrides: dict[str, Any]) -> dict:
    """The rig file's data with the drawn values set at their dotted keys (the sections a key
    needs are created: a ``sim.backlash.gap`` of a rig file without ``backlash:``)."""
    data = copy.deepcopy(rig_data)
    for key, value in overrides.items():
        *sections, last = key.split(".")
        node = data
        for part in sections:
            child = node.get(part)
            if not isinstance(child, dict):
                child = node[part] = {}
            node = child
        node[last] = value
    return data
