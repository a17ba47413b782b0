"""Speed of the simulated rig: 10 s of rig time with 1 kHz I/O in virtual time.

    python benchmarks/sim.py [--rig steel-beam] [--seconds 10] [--repeat 3] [--numpy] [--json]

Rows (best of ``--repeat`` runs each; wall seconds for ``--seconds`` of rig time):

* physics only      the truth model's exact transitions (``Stepper.advance``), no I/O
* sim via DAQ       ``daq.write(ao, do)`` + ``daq.read()`` every tick through the drivers' DAQ
                    contract (its validation included), with the *default sim options* (the schema
                    defaults: 6 coupled truth modes, 16-bit converters, no noise/nonlinearities) —
                    the figure behind ``realtime_factor`` (goal ≥ 20, i.e. ≤ 0.5 s for 10 s)
* sim via DAQ, rig  the same with the rig file's ``sim:`` section (backlash, friction, brake, drag,
                    armature current, noise, drift all on)
* full Rig stack    ``rig.command`` + ``rig.read`` + ``rig.read_engineering`` (drivers' sensors)
* python-control    ``control.input_output_response`` on ``control.ss`` of the same linear plant
                    (``build_plant(n_modes=6, coupling='coupled')``, outputs = the four ADC volts)

``--numpy``: the first four rows again on the sim's numpy reference path
(``labrig.sim.kernels.reference()``), interleaved with the default path's runs: the compiled
step's before and after in one invocation. The output names the path that ran (``sim_path``).

The input is the same 1 kHz sequence for every row, held for a sample period as the rig's DAC
holds it (ZOH). python-control interpolates its input linearly between the given points, so it is
given each value twice (at t_k and t_{k+1} − 1 ns): a staircase, the same ZOH input.

Equal accuracy: both are compared with an independent exact reference, scipy's
``cont2discrete(method='zoh')`` + ``dlsim`` of the same plant; error = max |y − y_ref| /
max |y_ref| over the four outputs. The sim's error is measured on a run with quantization off
(otherwise the 16-bit ADC is the error). python-control is run with atol = rtol·1e-6 at the
loosest rtol (1e-3, 1e-4, ...) whose error is within ``--accuracy`` (default 1e-6, the tests'
tolerance; searched on the first second, confirmed on the whole run); that run is the one timed —
the sim is then at least as accurate (its linear part is exact to rounding).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from labrig import config  # noqa: E402
from labrig.model.plant import build_plant  # noqa: E402
from labrig.rig import build_rig  # noqa: E402
from labrig.sim import RigSim, kernels  # noqa: E402


def command(n: int, dt: float) -> np.ndarray:
    """Armature volts: a slew-like bang–bang plus two sines (excites the modes, stays in range)."""
    t = np.arange(n) * dt
    return (3.0 * np.sign(np.sin(2 * np.pi * 0.25 * t)) + 2.0 * np.sin(2 * np.pi * 1.3 * t)
            + 1.0 * np.sin(2 * np.pi * 7.0 * t))


def _best(fn, repeat: int) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def _best_both(fn, repeat: int) -> tuple[float, float]:
    """Best of ``repeat`` on the default path and on the numpy reference path, interleaved."""
    best = [float("inf"), float("inf")]
    for _ in range(repeat):
        for i in (0, 1):
            with kernels.reference() if i else contextlib.nullcontext():
                t0 = time.perf_counter()
                fn()
                best[i] = min(best[i], time.perf_counter() - t0)
    return best[0], best[1]


def run_daq(cfg, u: np.ndarray, options) -> np.ndarray:
    """Write/read through the DAQ contract every tick; returns the ADC volts (n, n_ai)."""
    sim = RigSim(cfg, options=options)
    w = cfg.wiring
    live = (1 << w.enable_bit) | (1 << w.brake_bit)
    dac = (u / cfg.signal_chain.motor_gain).tolist()
    out = np.empty((len(u), sim.n_ai))
    with sim:
        write, read = sim.write, sim.read
        for k, v in enumerate(dac):
            write((v,), live)
            out[k] = read(0.1).ai
    return out


def run_physics(cfg, n: int, options) -> None:
    sim = RigSim(cfg, options=options)
    st = sim.stepper
    st.set_inputs(u=1.0, driven=True, brake=False)
    P = st.ticks_per_sample
    for _ in range(n):
        st.advance(P)


def run_rig(cfg, u: np.ndarray) -> None:
    rig = build_rig(cfg)
    with rig:
        rig.enable()
        for v in u.tolist():
            rig.command(v)
            rig.read_engineering(rig.read())


def linear_system(cfg):
    """(A, B, C) of the sim's default linear truth model, outputs in ADC volts."""
    p = build_plant(cfg, n_modes=6, coupling="coupled")
    chain = cfg.signal_chain
    scale = np.r_[chain.machine_unit, np.full(cfg.n_gauges, chain.strain_gain)]
    C = np.zeros((1 + cfg.n_gauges, p.nx))
    C[:, :p.nq] = scale[:, None] * p.C_hat
    order = [cfg.wiring.pot_channel, *cfg.wiring.strain_channels]
    Cai = np.zeros((1 + max(order), p.nx))
    Cai[order] = C
    return p.A, p.B, Cai


def reference(A, B, C, u, dt) -> np.ndarray:
    from scipy.signal import cont2discrete, dlsim
    Ad, Bd, Cd, Dd, _ = cont2discrete((A, B, C, np.zeros((C.shape[0], 1))), dt, method="zoh")
    # dlsim's y[k] is at t_k with u[k] applied over [t_k, t_k+1]; the sim's sample k is at t_{k+1}.
    _, y, _ = dlsim((Ad, Bd, Cd, Dd, dt), np.r_[u, 0.0][:, None])
    return y[1:]


def rel_error(y, ref) -> float:
    span = np.max(np.abs(ref), axis=0)
    keep = span > 0
    return float(np.max(np.max(np.abs(y - ref), axis=0)[keep] / span[keep]))


def run_python_control(A, B, C, u, dt, rtol):
    import control
    sys_ = control.ss(A, B, C, np.zeros((C.shape[0], 1)))
    n = len(u)
    # The ZOH staircase: each value at t_k and again just before t_{k+1}.
    tk = np.arange(n + 1) * dt
    T = np.empty(2 * n)
    T[0::2] = tk[:-1]
    T[1::2] = tk[1:] - 1e-9
    U = np.repeat(u, 2)
    T = np.r_[T, tk[-1]]
    U = np.r_[U, u[-1]]
    resp = control.input_output_response(sys_, T, U, t_eval=tk[1:],
                                         solve_ivp_kwargs={"rtol": rtol, "atol": rtol * 1e-6})
    return np.atleast_2d(resp.outputs).T


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rig", default="steel-beam")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--accuracy", type=float, default=1e-6)
    ap.add_argument("--numpy", action="store_true",
                    help="also the first four rows on the sim's numpy reference path")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)

    cfg = config.load(args.rig)
    dt = 1.0 / 1000.0
    n = int(round(args.seconds / dt))
    u = command(n, dt)
    rows: dict[str, float] = {}

    timed = {
        "physics only": (lambda: run_physics(cfg, n, {}), args.repeat),
        "sim via DAQ (default sim options)": (lambda: run_daq(cfg, u, {}), args.repeat),
        "sim via DAQ (rig file sim: section)": (lambda: run_daq(cfg, u, None), args.repeat),
        "full Rig stack (rig file sim: section)": (lambda: run_rig(cfg, u),
                                                   max(1, args.repeat - 1)),
    }
    numpy_rows: dict[str, float] = {}
    for name, (fn, rep) in timed.items():
        if args.numpy:
            rows[name], numpy_rows[name] = _best_both(fn, rep)
        else:
            rows[name], _ = _best(fn, rep)

    A, B, C = linear_system(cfg)
    ref = reference(A, B, C, u, dt)
    err_sim = rel_error(run_daq(cfg, u, {"quantization": False}), ref)
    # Find python-control's loosest tolerance meeting the target on the first second, then time the
    # whole run at it (tightening further if the full run misses the target).
    m = min(n, 1000)
    rtols = [10.0 ** -k for k in range(3, 13)]
    i = 0
    while (i < len(rtols) - 1
           and rel_error(run_python_control(A, B, C, u[:m], dt, rtols[i]), ref[:m])
           > args.accuracy / 5):
        i += 1
    while True:
        pc_rtol = rtols[i]
        pc_time, y_pc = _best(lambda rtol=pc_rtol: run_python_control(A, B, C, u, dt, rtol), 1)
        pc_err = rel_error(y_pc, ref)
        if pc_err <= args.accuracy or i == len(rtols) - 1:
            break
        i += 1
    rows[f"python-control input_output_response (rtol {pc_rtol:g})"] = pc_time

    t_default = rows["sim via DAQ (default sim options)"]
    result = {
        "rig": cfg.name,
        "sim_path": kernels.status(),
        "sim_seconds": args.seconds,
        "io_rate_hz": 1000.0,
        "wall_s": {k: round(v, 4) for k, v in rows.items()},
        "realtime_factor": args.seconds / t_default,
        "realtime_factor_rig_file": args.seconds / rows["sim via DAQ (rig file sim: section)"],
        "realtime_factor_physics": args.seconds / rows["physics only"],
        "realtime_factor_rig_stack": args.seconds / rows["full Rig stack (rig file sim: section)"],
        "speedup_vs_python_control": pc_time / t_default,
        "speedup_vs_python_control_physics": pc_time / rows["physics only"],
        "error_sim": err_sim,
        "error_python_control": pc_err,
        "python_control_rtol": pc_rtol,
        "accuracy_target": args.accuracy,
        "goal_met": bool(t_default <= 0.05 * args.seconds),
        **({"wall_s_numpy_path": {k: round(v, 4) for k, v in numpy_rows.items()}}
           if numpy_rows else {}),
        "python": platform.python_version(),
        "machine": platform.machine(),
    }
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"{args.seconds:g} s of {cfg.name} rig time, 1 kHz I/O, virtual time "
          f"(best of {args.repeat}); sim path: {result['sim_path']}")
    print(f"{'':52s} {'wall s':>8s} {'x real time':>12s}"
          + (f" {'numpy path s':>13s} {'speedup':>8s}" if numpy_rows else ""))
    for k, v in rows.items():
        extra = (f" {numpy_rows[k]:13.3f} {numpy_rows[k] / v:8.2f}" if k in numpy_rows else "")
        print(f"{k:52s} {v:8.3f} {args.seconds / v:12.1f}{extra}")
    print("realtime_factor (default sim options, via DAQ)      "
          f"{result['realtime_factor']:.1f}  (goal >= 20)")
    print("speedup_vs_python_control (same plant and input)    "
          f"{result['speedup_vs_python_control']:.1f}"
          f"  (physics only: {result['speedup_vs_python_control_physics']:.0f})")
    print(f"error vs exact ZOH reference: sim {err_sim:.1e}, python-control {pc_err:.1e} "
          f"at rtol {pc_rtol:g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
