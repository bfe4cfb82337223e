#!/usr/bin/env python3
"""GPU benchmark of the CUDA backend (not a test): one short run on a machine with a GPU.

    python benchmarks/gpu.py --json gpu.json [--write docs/performance.md]

What it measures, in one process, with the device named:

* drone-steps/s of the paper scenario (classical backstepping, eqs. 48-49,
  30 s at dt = 1 ms) for N = 10^3, 10^4, 10^5, 10^6 runs on the GPU (the
  kernel compiled beforehand; the time is ``BatchResult.wall_time``: host to
  device copies, kernels and copies back), stopping early when the next N
  would not fit in ``--budget`` seconds;
* the CPU backend on all cores for N = 10^3 and 10^4, in the same process;
* agreement of the two backends on the smallest N both ran: statuses, and the
  largest relative difference of every metric (``docs/gpu.md`` says what
  to expect and why);
* a 10,000 x 3 sweep (``examples/sweep_robustness.toml``, 30 s runs) with
  ``--backend cuda`` and with the CPU backend, wall time of each (wind
  sampling and Parquet writing included).

To fit a short device session, split it: ``--sweep-runs 0 --json a.json``,
then ``--ns '' --cpu-ns '' --combine a.json --write docs/performance.md``.
``--write`` replaces the GPU section of ``docs/performance.md`` (between
``<!-- gpu:start -->`` and ``<!-- gpu:end -->``) with the measured table.
Nothing here is estimated: what was not measured is not written.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
GPU_START = "<!-- gpu:start -->"
GPU_END = "<!-- gpu:end -->"


def _loadavg() -> list[float]:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:  # pragma: no cover
        return []


def device_info() -> dict[str, Any]:
    from numba import cuda
    from numba.core import config

    host = {"cpu": platform.processor() or platform.machine(), "cpu_cores": os.cpu_count()}
    if config.ENABLE_CUDASIM:  # a smoke test of this script, not a measurement
        return {"name": "numba-cuda simulator (not a GPU)", "compute_capability": [0, 0],
                "memory_GiB": 0, "driver": "none", **host}  # fmt: skip
    dev = cuda.get_current_device()
    name = dev.name.decode() if isinstance(dev.name, bytes) else str(dev.name)
    free, total = cuda.current_context().get_memory_info()
    return {
        "name": name,
        "compute_capability": list(dev.compute_capability),
        "memory_GiB": round(total / 2**30, 1),
        "driver": ".".join(str(v) for v in cuda.cudadrv.driver.driver.get_version()),
        **host,
    }


def paper_inputs(n: int) -> Any:
    """N copies of the paper scenario's backstepping run, as stacked arrays."""
    import numpy as np

    from quadblf import Backstepping
    from quadblf.sim.batch import BatchInputs, Run, pack_runs

    one = pack_runs([Run(Backstepping())])

    def rep(a: Any) -> Any:
        return np.ascontiguousarray(np.repeat(a, n, axis=0))

    return BatchInputs(P=rep(one.P), C=rep(one.C), R=rep(one.R), y0=rep(one.y0),
                       bounds=rep(one.bounds))  # fmt: skip


def batch_rate(n: int, backend: str, duration: float) -> dict[str, Any]:
    from quadblf import SimSettings
    from quadblf.sim.batch import simulate_arrays

    settings = SimSettings(duration=duration)
    inputs = paper_inputs(n)
    tic = time.perf_counter()
    out = simulate_arrays(inputs, settings=settings, backend=backend)
    total = time.perf_counter() - tic
    return {
        "n": n,
        "backend": backend,
        "kernel_s": out.wall_time,
        "total_s": total,
        "drone_steps_per_s": n * settings.n_steps / out.wall_time,
        "all_completed": bool(out.success.all()),
        "values": out.values,
    }


def agreement(cpu: Any, gpu: Any) -> dict[str, Any]:
    """Statuses equal? Largest relative difference of each metric column."""
    import numpy as np

    from quadblf.results import table as MT

    # each slot of the metric vector by its column name (rmse_phi, ...)
    names = {}
    for m in MT.METRICS:
        if m.slot is not None:
            for k, c in enumerate(m.columns() if m.axes else (m.name,)):
                names[m.slot + k] = c
    same_status = bool(np.array_equal(cpu[:, MT.M_STATUS], gpu[:, MT.M_STATUS]))
    both_nan = np.isnan(cpu) & np.isnan(gpu)
    scale = np.maximum(np.abs(cpu), 1e-300)
    rel = np.where(both_nan, 0.0, np.abs(gpu - cpu) / scale)
    worst = {}
    for j in range(cpu.shape[1]):
        worst[names.get(j, str(j))] = float(np.nanmax(rel[:, j]))
    return {"same_status": same_status, "max_rel_diff": worst,
            "max_rel_diff_all": float(np.nanmax(rel))}  # fmt: skip


def sweep_time(path: Path, runs: int, backend: str) -> dict[str, Any]:
    from quadblf import SimSettings
    from quadblf.sim.batch import Run, simulate_batch
    from quadblf.sweep import load_sweep, run_sweep

    spec = load_sweep(path, runs=runs)
    for entry in spec.controllers:  # compiled (GPU) or loaded (CPU) before the clock starts
        warm_runs = [Run(entry.controller)]
        simulate_batch(warm_runs, settings=SimSettings(duration=0.01), backend=backend)
    with tempfile.TemporaryDirectory() as tmp:
        tic = time.perf_counter()
        table = run_sweep(spec, Path(tmp) / "out", progress=False, backend=backend)
        wall = time.perf_counter() - tic
    return {"runs": runs, "controllers": len(spec.controllers), "backend": backend,
            "wall_s": wall, "rows": len(table), "file": path.name}  # fmt: skip


def warm(backend: str) -> float:
    """Compile (CPU: load) the backstepping batch kernel; seconds taken."""
    tic = time.perf_counter()
    batch_rate(2, backend, 0.01)
    return time.perf_counter() - tic


def render(res: dict[str, Any]) -> str:
    d = res["device"]
    lines = [
        GPU_START,
        "## GPU backend (`benchmarks/gpu.py`)",
        "",
        f"Measured {res['date']} on {d['name']} (compute capability "
        f"{'.'.join(map(str, d['compute_capability']))}, {d['memory_GiB']} GiB, driver "
        f"{d['driver']}), CPU backend on the same machine's {d['cpu_cores']} cores in the "
        f"same session. Load average before {res['load_before']}, after {res['load_after']}.",
        "",
        "| workload | backend | drone-steps/s | time |",
        "| --- | --- | ---: | ---: |",
    ]
    for r in res["batch"]:
        lines.append(
            f"| paper scenario, N = {r['n']:,} | {r['backend']} | "
            f"{r['drone_steps_per_s']:.3g} | kernel {r['kernel_s']:.2f} s |"
        )
    for s in res.get("sweep", []):
        lines.append(
            f"| sweep {s['runs']:,} x {s['controllers']} (`{s['file']}`) | {s['backend']} "
            f"| | {s['wall_s']:.1f} s (wind sampling, Parquet included) |"
        )
    a = res.get("agreement")
    if a:
        lines += [
            "",
            f"Agreement at N = {a['n']:,}: statuses equal: {a['same_status']}; largest relative "
            f"difference of any metric {a['max_rel_diff_all']:.2g}.",
        ]
    if res.get("compile_s") is not None:
        lines += ["", f"Kernel compile on first use: {res['compile_s']:.0f} s (backstepping)."]
    lines.append(GPU_END)
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ns", default="1000,10000,100000,1000000", help="GPU batch sizes")
    ap.add_argument("--cpu-ns", default="1000,10000", help="CPU batch sizes")
    ap.add_argument("--duration", type=float, default=30.0, help="flight time per run (s)")
    ap.add_argument("--sweep-runs", type=int, default=10000, help="0: no sweep")
    ap.add_argument("--sweep-file", type=Path, default=REPO / "examples" / "sweep_robustness.toml")
    ap.add_argument("--no-cpu-sweep", action="store_true", help="time the sweep on the GPU only")
    ap.add_argument("--budget", type=float, default=420.0, help="seconds for the GPU batches")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    ap.add_argument("--write", type=Path, default=None, help="docs/performance.md to update")
    ap.add_argument(
        "--combine",
        type=Path,
        nargs="*",
        default=[],
        help="--json files of earlier runs on the same device whose rows join this run's "
        "(to split the measurement into shorter commands)",
    )
    args = ap.parse_args(argv)

    from quadblf.sim.gpu import require_cuda

    require_cuda()
    res: dict[str, Any] = {
        "date": _dt.date.today().isoformat(),
        "load_before": _loadavg(),
        "device": device_info(),
    }
    print(json.dumps(res["device"]), flush=True)
    gpu_ns = [int(v) for v in args.ns.split(",") if v]
    cpu_ns = [int(v) for v in args.cpu_ns.split(",") if v]
    res["compile_s"] = warm("cuda") if gpu_ns else None
    if cpu_ns:
        warm("cpu")
    print(f"compiled in {res['compile_s']} s", flush=True)
    res["batch"] = []
    values: dict[tuple[str, int], Any] = {}
    spent = 0.0
    for n in gpu_ns:
        last = res["batch"][-1] if res["batch"] else None
        if last is not None and spent + last["kernel_s"] * n / last["n"] > args.budget:
            print(f"N = {n}: skipped (would pass the {args.budget:.0f}-s budget)", flush=True)
            continue
        r = batch_rate(n, "cuda", args.duration)
        spent += r["kernel_s"]
        values[("cuda", n)] = r.pop("values")
        res["batch"].append(r)
        print(json.dumps(r), flush=True)
    for n in cpu_ns:
        r = batch_rate(n, "cpu", args.duration)
        values[("cpu", n)] = r.pop("values")
        res["batch"].append(r)
        print(json.dumps(r), flush=True)
    common = sorted({n for b, n in values if b == "cpu"} & {n for b, n in values if b == "cuda"})
    if common:
        n = common[0]
        res["agreement"] = {"n": n, **agreement(values[("cpu", n)], values[("cuda", n)])}
        print(json.dumps(res["agreement"]), flush=True)
    res["sweep"] = []
    if args.sweep_runs:
        for backend in ("cuda",) if args.no_cpu_sweep else ("cuda", "cpu"):
            s = sweep_time(args.sweep_file, args.sweep_runs, backend)
            res["sweep"].append(s)
            print(json.dumps(s), flush=True)
    res["load_after"] = _loadavg()
    for path in args.combine:
        old = json.loads(path.read_text())
        if old["device"]["name"] != res["device"]["name"]:
            raise SystemExit(f"{path}: measured on {old['device']['name']}, not this device")
        res["batch"] = old.get("batch", []) + res["batch"]
        res["sweep"] = old.get("sweep", []) + res["sweep"]
        if res.get("agreement") is None:
            res["agreement"] = old.get("agreement")
        res["load_before"] = old["load_before"]
        res["compile_s"] = res["compile_s"] or old.get("compile_s")
    md = render(res)
    print(md)
    if args.json:
        args.json.write_text(json.dumps(res, indent=1))
    if args.write:
        old = args.write.read_text()
        if GPU_START in old and GPU_END in old:
            head, rest = old.split(GPU_START, 1)
            new = head + md + rest.split(GPU_END, 1)[1]
        else:
            new = old.rstrip() + "\n\n" + md + "\n"
        tmp = args.write.with_name(args.write.name + ".tmp")
        tmp.write_text(new)
        tmp.replace(args.write)
        print(f"wrote the GPU section of {args.write}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(REPO / "src"))
    sys.exit(main())
