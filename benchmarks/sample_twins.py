"""ns per call of the two compiled twins of drivers/_sample.c beside their Python paths.

    python -P benchmarks/sample_twins.py [--repeat 7] [--rig solar-panel]

Rows, ns per call (best of ``--repeat`` runs of ~0.1 s each; the Python and the compiled path
alternate, run by run, so a load that comes and goes lands on both):

* ``Sample.from_packed``  the simulated rig's sample: t, seq, the rig's volts as packed float64s
                          (``n_ai`` of them), di, status 0 — the Python method
                          (``drivers.sample.python_from_packed``) and the compiled one
* ``Sample.from_floats``  the other backends' sample (a fresh list of floats), which ends in
                          from_packed: with the Python and with the compiled one in its place
* ``read_tick convert``   θ and the strains from a Sample's ai as ``Rig.read_tick`` takes them:
                          the generated converter (``labrig.rig._converter``: ``ai.tolist()`` and
                          straight-line Python) and its compiled twin (``drivers._sample.Converter``
                          on the array's doubles), the rig file's nominal sensors, a read-only
                          view as the simulated rig hands it

Baselines, same run: a call of a Python function of one argument that returns it (the floor of
any Python-level call), and ``numpy.frombuffer(raw)`` (the compiled from_packed's own floor: the
view it builds by calling numpy).
"""

from __future__ import annotations

import argparse
import struct
import sys
import timeit
import types

import numpy as np


def _best_ns(timer: timeit.Timer, repeat_s: float = 0.1) -> float:
    n, _ = timer.autorange()
    n = max(1, int(n * repeat_s / 0.2))
    return timer.timeit(n) / n * 1e9


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--rig", default="solar-panel")
    args = ap.parse_args(argv)

    import drivers.sample as ds
    from drivers.sample import Sample, python_from_packed
    from labrig.rig import _converter, _tick_converter, build_rig, converter_status

    print(f"drivers.sample: {ds.kernel_status()}")
    print(f"labrig.rig converter: {converter_status()}")
    kernel = ds.compiled()
    rig = build_rig(args.rig)
    n_ai = rig.daq.n_ai
    volts = [0.3 * np.sin(k + 1.0) for k in range(n_ai)]
    raw = struct.pack(f"={n_ai}d", *volts)
    ai = np.frombuffer(raw)
    twin = _converter(rig.pot, rig.gauges)
    compiled_conv = _tick_converter(rig.pot, rig.gauges)
    python_packed = types.MethodType(python_from_packed, Sample)
    ns = {"t": 0.125, "seq": 125, "raw": raw, "di": 3, "st": 0, "ai": ai, "volts": volts,
          "np": np}

    def same(stmt: str, **fns) -> dict[str, timeit.Timer]:
        return {k: timeit.Timer(stmt, globals={**ns, "f": f}) for k, f in fns.items()}

    rows: list[tuple[str, dict[str, timeit.Timer]]] = [
        ("Sample.from_packed", same("f(t, seq, raw, di, st)", python=python_packed,
                                    compiled=Sample.from_packed)),
        ("read_tick convert", same("f(ai)", python=twin, compiled=compiled_conv)),
    ]
    base = {"python call f(x)": timeit.Timer("f(ai)", globals={**ns, "f": lambda x: x}),
            "np.frombuffer(raw)": timeit.Timer("f(raw)", globals={**ns, "f": np.frombuffer})}
    # from_floats ends in Sample.from_packed: timed with each one in its place
    installed = Sample.__dict__["from_packed"]
    floats = {"python": classmethod(python_from_packed), "compiled": installed}
    ff = timeit.Timer("f(t, seq, volts, di, st)", globals={**ns, "f": Sample.from_floats})

    best: dict[tuple[str, str], float] = {}
    try:
        for _ in range(args.repeat):
            for name, timers in rows:
                for path, timer in timers.items():
                    if path == "compiled" and kernel is None:
                        continue
                    key = (name, path)
                    best[key] = min(best.get(key, float("inf")), _best_ns(timer))
            for path, fp in floats.items():
                if path == "compiled" and kernel is None:
                    continue
                setattr(Sample, "from_packed", fp)  # noqa: B010 - the method swapped for a row
                key = ("Sample.from_floats", path)
                best[key] = min(best.get(key, float("inf")), _best_ns(ff))
            for name, timer in base.items():
                best[(name, "")] = min(best.get((name, ""), float("inf")), _best_ns(timer))
    finally:
        setattr(Sample, "from_packed", installed)  # noqa: B010 - put back as imported

    print(f"{args.rig}: {n_ai} volts a sample, {len(rig.gauges)} gauges; ns per call, best of "
          f"{args.repeat}")
    print(f"  {'':22s} {'python':>9s} {'compiled':>9s} {'saved':>7s}")
    for name in ("Sample.from_packed", "Sample.from_floats", "read_tick convert"):
        py = best[(name, "python")]
        c = best.get((name, "compiled"))
        if c is None:
            print(f"  {name:22s} {py:9.0f} {'-':>9s}")
        else:
            print(f"  {name:22s} {py:9.0f} {c:9.0f} {py - c:7.0f}")
    print("  baselines: " + ", ".join(f"{k} {best[(k, '')]:.0f}" for k in base))
    return 0


if __name__ == "__main__":
    sys.exit(main())
