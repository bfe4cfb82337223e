"""Compute per control step of every method of "Keeping inside the bounds", in one run.

    python benchmarks/bounds_compute.py [DURATION] [--json FILE]

Flies each method of :data:`quadblf.experiments.bounds_study.METHODS` on the real
Mambo with rotor limits (the paper trajectory, DURATION s, default 30), one after the
other in this process, after a warm-up run of each (so nothing compiles or builds
while timed), and prints for each: its control period, the median, 99th percentile
and largest time of a call of a host controller (MPC, CBF filter), and the whole
loop's time per 1-ms plant step (every method: plant, law and host calls), with the
process's CPU seconds beside the wall time of the run, the machine and its load.
"""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np


def main(argv: list[str]) -> int:
    from quadblf.experiments.bounds_study import METHODS, _controller
    from quadblf.model.dynamics import PlantSettings
    from quadblf.sim.settings import SimSettings
    from quadblf.sim.single import simulate

    out_json = None
    if "--json" in argv:
        i = argv.index("--json")
        out_json = argv[i + 1]
        argv = argv[:i] + argv[i + 2 :]
    duration = float(argv[0]) if argv else 30.0
    plant = PlantSettings(rotor_saturation=True)
    rows = []
    for m in METHODS:  # warm-up: compiles and builds, not timed
        simulate(_controller(m, "mambo", False), plant=plant, settings=SimSettings(duration=0.2))
    load0 = os.getloadavg()[0]
    for m in METHODS:
        ctrl = _controller(m, "mambo", False)
        cpu0, wall0 = time.process_time(), time.perf_counter()
        r = simulate(ctrl, plant=plant, settings=SimSettings(duration=duration))
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
        row = {
            "method": m,
            "status": r.status.value,
            "period_ms": 1e3 / ctrl.rate if hasattr(ctrl, "rate") else 1.0,
            "step_us": 1e6 * r.wall_time / round(duration / 1e-3),
            "run_wall_s": wall,
            "run_cpu_s": cpu,
        }
        if r.host:
            c = r.host["call_s"]
            row.update(
                calls=int(c.size),
                median_ms=1e3 * float(np.median(c)),
                p99_ms=1e3 * float(np.percentile(c, 99)),
                max_ms=1e3 * float(c.max()),
                over_period=int(np.count_nonzero(c > r.host["period_s"])),
            )
        rows.append(row)
    from suite import machine_info  # benchmarks/ is on sys.path (run as a script)

    machine = {
        **machine_info(),
        "load_before": load0,
        "load_after": os.getloadavg()[0],
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }
    print(
        f"# {machine['cpu']}, {machine['cores']} cores, load {load0:.2f} -> "
        f"{machine['load_after']:.2f}, {machine['date']}, {duration:g}-s runs"
    )
    print(
        "| method | control period (ms) | call median (ms) | call p99 (ms) | call max (ms) "
        "| calls over the period | loop per 1-ms step (us) | run wall (s) | run CPU (s) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:

        def f(k: str, fmt: str = ".3g", r: dict = r) -> str:
            return format(r[k], fmt) if k in r else "-"

        print(
            f"| {r['method']} | {f('period_ms')} | {f('median_ms')} | {f('p99_ms')} | "
            f"{f('max_ms')} | {f('over_period', 'd')} | {f('step_us')} | "
            f"{f('run_wall_s')} | {f('run_cpu_s')} |"
        )
    if out_json:
        with open(out_json, "w") as fh:
            json.dump({"machine": machine, "rows": rows}, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
