"""The MPC's IPOPT options against others, on the section's own runs, in one process.

    python benchmarks/mpc_solver_options.py [REPEATS] [DURATION] [--json FILE]

Flies the MPC runs of "Keeping inside the bounds" (the paper's plant, the Mambo
with rotor limits, and the Mambo's first two perturbed draws: wind, gust, noise,
mass error) with the options :func:`quadblf.control.mpc._build_problem` sets
(``current``) and with the options it set before (``before``: IPOPT's
gradient-based NLP scaling and ``mu_init = 1e-4`` on warm starts), the variants
taking turns, REPEATS times each (default 3), DURATION s a run (default 30). It
prints, per run and variant, the process CPU seconds of the run (min and median),
IPOPT's mean and largest iterations per solve, the median call, the calls over
the 20-ms period, the fallbacks and the run's violations, margin and RMSE x: the
results must agree while the time falls. The machine and its load are printed
with the table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from typing import Any

import numpy as np

VARIANTS: dict[str, dict[str, Any]] = {
    "before": {"nlp_scaling_method": "gradient-based", "mu_init": 1e-4},
    "current": {},
}
CASES = (("paper", "nominal"), ("mambo", "nominal"), ("mambo", "draw 1"), ("mambo", "draw 2"))


def main(argv: list[str]) -> int:
    import quadblf.control.mpc as mpc
    from quadblf.experiments import bounds_study as study

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("repeats", nargs="?", type=int, default=3, help="runs per case and options")
    ap.add_argument("duration", nargs="?", type=float, default=30.0, help="s per run")
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args(argv)
    repeats, duration, out_json = args.repeats, args.duration, args.json

    build = mpc._build_problem
    extra: dict[str, Any] = {}
    last: dict[str, float] = {}

    def patched(context: Any, weights: Any, settings: Any) -> Any:
        opts = tuple(sorted({**dict(settings.ipopt_options), **extra}.items()))
        return build(context, weights, dataclasses.replace(settings, ipopt_options=opts))

    stats = mpc.MPCPolicy.stats

    def keep_stats(self: Any) -> dict[str, float]:
        r = stats(self)
        last.update(r)
        return r

    mpc._build_problem = patched  # type: ignore[assignment]
    mpc.MPCPolicy.stats = keep_stats  # type: ignore[method-assign]
    tasks = {
        (t[0], t[1]): t
        for t in study.bounds_tasks(["paper", "mambo"], 2, duration)
        if t[2] == "mpc"
    }
    study._fly(tasks[CASES[0]], 0.2)  # loads the compiled kernels, builds CasADi once
    load0 = os.getloadavg()[0]
    cpu: dict[tuple[str, str, str], list[float]] = {}
    info: dict[tuple[str, str, str], dict[str, Any]] = {}
    for _ in range(repeats):
        for case in CASES:
            for name, opts in VARIANTS.items():
                extra.clear()
                extra.update(opts)
                c0 = time.process_time()
                row = study._fly(tasks[case], duration)
                key = (*case, name)
                cpu.setdefault(key, []).append(time.process_time() - c0)
                info[key] = {
                    "iterations_mean": last["iterations_mean"],
                    "iterations_max": last["iterations_max"],
                    "median_ms": row["median_ms"],
                    "over_period": row["over_period"],
                    "fallbacks": row["fallbacks"],
                    "violations": row["violations"],
                    "margin": row["margin"],
                    "rmse_x": row["rmse_x"],
                }
    from suite import machine_info  # benchmarks/ is on sys.path (run as a script)

    machine = {**machine_info(), "load_before": load0, "load_after": os.getloadavg()[0]}
    print(
        f"# {machine['cpu']}, {machine['cores']} cores, load {load0:.2f} -> "
        f"{machine['load_after']:.2f}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
        f"{duration:g}-s runs, {repeats} each, the variants taking turns"
    )
    print(
        "| run | options | CPU s (min / median) | iterations (mean / max) | call median (ms) "
        "| calls over 20 ms | fallbacks | violations | margin | RMSE x (m) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    rows = []
    for case in CASES:
        for name in VARIANTS:
            key = (*case, name)
            c, i = cpu[key], info[key]
            rows.append({"variant": case[0], "case": case[1], "options": name, "cpu_s": c, **i})
            print(
                f"| {case[0]} {case[1]} | {name} | {min(c):.2f} / {float(np.median(c)):.2f} | "
                f"{i['iterations_mean']:.2f} / {i['iterations_max']:.0f} | {i['median_ms']:.2f} | "
                f"{i['over_period']} | {i['fallbacks']:.0f} | {i['violations']} | "
                f"{i['margin']:.4f} | {i['rmse_x']:.5f} |"
            )
    if out_json:
        with open(out_json, "w") as fh:
            json.dump({"machine": machine, "rows": rows}, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
