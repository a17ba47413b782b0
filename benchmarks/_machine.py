"""CPU accounting shared by the timing benchmarks: this process's CPU, the whole machine's, the
hypervisor's steal (time a virtual CPU was ready to run and the host ran something else), and a
fixed baseline workload that figures from two runs, or two machines, compare through."""

from __future__ import annotations

import os
import resource


def own_cpu_s() -> float:
    """CPU seconds of this process so far (user + system)."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _proc_stat() -> list[int]:
    try:
        with open("/proc/stat") as f:
            return [int(x) for x in f.readline().split()[1:]]
    except OSError:
        return []


def machine_busy_s() -> float:
    """CPU seconds the whole machine's CPUs ran something so far (user, nice, system, irq, softirq
    from /proc/stat; steal, idle and iowait excluded; 0 where there is no /proc/stat)."""
    v = _proc_stat()
    if not v:
        return 0.0
    return (v[0] + v[1] + v[2] + v[5] + v[6]) / os.sysconf("SC_CLK_TCK")


def steal_s() -> float:
    """CPU seconds stolen by the hypervisor so far, over all CPUs (0 on bare metal or without
    /proc)."""
    v = _proc_stat()
    return v[7] / os.sysconf("SC_CLK_TCK") if len(v) > 7 else 0.0


def others_cpu_percent(busy0: float, own0: float, wall: float) -> float:
    """% of a core the rest of the machine used since (busy0, own0), over ``wall`` s."""
    return max(0.0, (machine_busy_s() - busy0) - (own_cpu_s() - own0)) / wall * 100.0


def steal_percent(steal0: float, wall: float) -> float:
    """% of a core the hypervisor stole since steal0, over ``wall`` s (all CPUs summed)."""
    return max(0.0, steal_s() - steal0) / wall * 100.0


def baseline_workload_s(rounds: int) -> float:
    """Wall seconds of a fixed workload of the simulated rig's kind, independent of labrig:
    ``rounds`` rounds of a 36×36 matrix–vector product and a Python loop over its floats."""
    import time

    import numpy as np

    rng = np.random.default_rng(0)
    A = rng.standard_normal((36, 36)) * 0.1
    z = rng.standard_normal(36)
    t0 = time.perf_counter()
    acc = 0.0
    for _ in range(rounds):
        z = A.dot(z)
        for v in z.tolist():
            acc += v if v > 0.0 else -v
        z *= 1.0 / (1.0 + acc * 1e-12)
    return time.perf_counter() - t0


def set_rt() -> str:
    """SCHED_FIFO for this process, as ``labrig slew --rt`` asks for it; the outcome, as text."""
    from labrig.loop import RT_PRIORITY, set_rt_priority

    try:
        set_rt_priority()
        return f"SCHED_FIFO {RT_PRIORITY}"
    except (AttributeError, OSError) as exc:
        return f"not set ({exc})"


def thread_timed(fn, store: list):
    """``fn`` wrapped to append the calling thread's CPU seconds per call (time.thread_time) to
    ``store``."""
    import time

    tt = time.thread_time

    def timed(*a, **k):
        t0 = tt()
        r = fn(*a, **k)
        store.append(tt() - t0)
        return r

    return timed
