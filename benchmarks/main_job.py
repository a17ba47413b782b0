"""The main job, run as a user runs it, many times in a row: how many runs end without an interlock.

    python -P benchmarks/main_job.py [--sim N] [--emulator N] [--deg D] [--json]

Each run is a fresh ``labrig slew --deg D --json`` process (the Quick start's command; recorded
into a temporary directory), first N on the in-process simulated rig (``--backend sim``, the
default), then N through the emulated serial device (``--backend emulator``). Printed per run:
exit status, final angle, overruns, samples skipped, the largest period error, and whether the
armed phase kept real time; then per backend the count of runs that ended "ok" and the machine's
steal (the hypervisor's share) while they ran. With ``--json``, one object of those figures.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import steal_percent, steal_s  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def one_run(backend: str, deg: float, record: Path) -> dict:
    cmd = [sys.executable, "-m", "labrig.cli", "slew", "--deg", str(deg), "--backend", backend,
           "--record", str(record), "--json", "--rerun", "off"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    t0, s0 = time.monotonic(), steal_s()
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=record, timeout=300)
    wall = time.monotonic() - t0
    row = {"backend": backend, "exit_code": p.returncode, "wall_s": round(wall, 2),
           "steal_percent": round(steal_percent(s0, wall), 2)}
    try:
        res = json.loads(p.stdout.strip().splitlines()[-1])
    except (ValueError, IndexError):
        row.update(exit_status=f"no JSON: {p.stderr.strip()[-200:]}")
        return row
    loop = res["loop"]
    row.update(exit_status=res["exit_status"], interlocks=res["interlocks"],
               final_angle_deg=res["final_angle_deg"], overruns=loop["overruns"],
               skipped_samples=loop["skipped_samples"],
               period_error_max_us=loop["period_error_us"]["max"],
               kept_real_time=loop.get("kept_real_time"), behind_s=loop.get("behind_s"))
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim", type=int, default=20, metavar="N",
                    help="runs on --backend sim (default 20)")
    ap.add_argument("--emulator", type=int, default=10, metavar="N",
                    help="runs on --backend emulator (default 10)")
    ap.add_argument("--deg", type=float, default=30.0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix="labrig-main-job-") as tmp:
        for backend, n in (("sim", a.sim), ("emulator", a.emulator)):
            for i in range(n):
                row = one_run(backend, a.deg, Path(tmp))
                rows.append(row)
                if not a.json:
                    print(f"{backend:8s} {i + 1:2d}/{n}  {row['exit_status']:16s} "
                          f"{row.get('final_angle_deg', float('nan')):8.3f}°  "
                          f"overruns {row.get('overruns', '-'):>4}  "
                          f"skipped {row.get('skipped_samples', '-'):>4}  max period error "
                          f"{row.get('period_error_max_us', float('nan')):8.0f} µs  real time "
                          f"{row.get('kept_real_time')}  steal {row['steal_percent']:.1f} %",
                          flush=True)
    summary = {}
    for backend in ("sim", "emulator"):
        rs = [r for r in rows if r["backend"] == backend]
        if not rs:
            continue
        not_ok = {r["exit_status"] for r in rs if r["exit_status"] != "ok"}
        summary[backend] = {"runs": len(rs), "ok": sum(r["exit_status"] == "ok" for r in rs),
                            "interlocked": sorted(not_ok),
                            "kept_real_time": sum(bool(r.get("kept_real_time")) for r in rs),
                            "overruns_max": max((r.get("overruns", 0) or 0) for r in rs),
                            "steal_percent_max": max(r["steal_percent"] for r in rs)}
    if a.json:
        print(json.dumps({"summary": summary, "runs": rows}))
    else:
        for backend, s in summary.items():
            print(f"{backend}: {s['ok']} of {s['runs']} runs ok "
                  f"(kept real time {s['kept_real_time']}), "
                  f"not ok: {', '.join(s['interlocked']) or 'none'}; "
                  f"overruns max {s['overruns_max']}, steal max {s['steal_percent_max']:.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
