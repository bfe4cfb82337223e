#!/usr/bin/env python3
"""quadblf benchmark suite (not a test): prints a table and writes docs/performance.md.

Run it with ``quadblf bench`` (or ``python benchmarks/suite.py``). What it measures,
on the paper scenario (eqs. 48-49, 30 s at dt = 1 ms, i.e. 30 000 RK4 steps):

* one warm run per controller: median of ``--repeats`` calls of ``simulate()``
  (the whole call, result object included) and of the kernel alone;
* the first result in a fresh process, with a warm JIT cache and without one
  (an empty ``NUMBA_CACHE_DIR``: everything is compiled);
* batch throughput (drone-steps per second) for N = 1, 100, 10 000 runs of the
  classical backstepping paper scenario, with 1 thread and with all threads,
  and the memory of the 10 000-run batch (no time series) in a fresh process;
* the same paper run with ``NUMBA_DISABLE_JIT=1`` (the interpreted code), as
  a ratio;
* RotorPy's SE3 controller, 30 s at 1 kHz (``benchmarks/peers/rotorpy_se3.py``,
  in its own virtual environment), as a ratio; skipped with a message when
  RotorPy cannot be found or installed;
* optionally (``--simd``) the vectorisation options of ``benchmarks/simd_options.py``.

Every ratio is measured in the same run; absolute times on a shared machine
vary, so the load average before and after is recorded too.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
PAPER_STEPS = 30_000


# ---------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------


def _run_python(code: str, *, env: dict[str, str] | None = None, timeout: float = 3600) -> tuple:
    """Run ``code`` in a fresh interpreter; return (wall seconds, last stdout line as JSON)."""
    full_env = {**os.environ, **(env or {})}
    tic = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        env=full_env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    wall = time.perf_counter() - tic
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark subprocess failed:\n{proc.stderr[-2000:]}")
    return wall, json.loads(proc.stdout.strip().splitlines()[-1])


def _loadavg() -> list[float]:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:  # pragma: no cover
        return []


def machine_info() -> dict[str, Any]:
    """CPU, cores, versions and date."""
    import llvmlite
    import numba
    import numpy

    import quadblf

    cpu = platform.processor() or platform.machine()
    flags = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name") and cpu in ("", platform.machine()):
                cpu = line.split(":", 1)[1].strip()
            if line.startswith("flags") and not flags:
                have = set(line.split(":", 1)[1].split())
                flags = " ".join(f for f in ("avx2", "fma", "avx512f") if f in have)
    except OSError:  # pragma: no cover
        pass
    return {
        "date": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "cpu": cpu,
        "simd": flags,
        "cores": os.cpu_count(),
        "numba_threads": numba.config.NUMBA_NUM_THREADS,
        "threading_layer": _threading_layer(),
        "os": platform.platform(),
        "libc": " ".join(platform.libc_ver()),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "numba": numba.__version__,
        "llvmlite": llvmlite.__version__,
        "quadblf": quadblf.__version__,
        "numba_cpu": numba.config.CPU_NAME or _host_cpu(),
    }


def _host_cpu() -> str:
    import llvmlite.binding as ll

    return str(ll.get_host_cpu_name())


def _threading_layer() -> str:
    import numba

    from quadblf.control import Backstepping
    from quadblf.sim.batch import Run, simulate_batch
    from quadblf.sim.settings import SimSettings

    simulate_batch([Run(Backstepping())] * 2, settings=SimSettings(duration=0.01))
    try:
        return str(numba.threading_layer())
    except ValueError:  # pragma: no cover
        return "?"


# ---------------------------------------------------------------------------
# measurements
# ---------------------------------------------------------------------------


def _controllers() -> dict[str, Any]:
    """The paper's controllers, then every other registered built-in (default presets)."""
    from quadblf.control import (
        BLF,
        MAMBO_LIMITS_GAINS,
        Adaptive,
        AdaptiveGains,
        Backstepping,
        BLFGains,
        registry,
    )
    from quadblf.experiments.paper import baseline_names

    out: dict[str, Any] = {
        "backstepping": Backstepping(),
        "adaptive (paper gains)": Adaptive(gains=AdaptiveGains()),
        "adaptive (MAMBO_LIMITS_GAINS)": Adaptive(gains=MAMBO_LIMITS_GAINS),
        "BLF": BLF(gains=BLFGains()),  # the paper's gains, on every revision
    }
    for name in baseline_names():
        cls = registry.get(name)
        out[f"{name} ({cls.default_preset} preset)"] = registry.make(cls)
    return out


def bench_single(repeats: int, duration: float) -> dict[str, dict[str, float]]:
    """Median (and min) wall time of simulate() and of its kernel, per controller (warm).

    The controllers take turns (round robin), so that load from other processes
    on a shared machine affects them alike.
    """
    from quadblf.sim.settings import SimSettings
    from quadblf.sim.single import simulate

    settings = SimSettings(duration=duration)
    ctrls = _controllers()
    total: dict[str, list[float]] = {k: [] for k in ctrls}
    kernel: dict[str, list[float]] = {k: [] for k in ctrls}
    status = {}
    for ctrl in ctrls.values():
        simulate(ctrl, settings=settings)  # compile / load, warm caches
    for _ in range(repeats):
        for name, ctrl in ctrls.items():
            tic = time.perf_counter()
            r = simulate(ctrl, settings=settings)
            total[name].append(time.perf_counter() - tic)
            kernel[name].append(r.wall_time)
            status[name] = r.status.value
    return {
        name: {
            "total_s": statistics.median(total[name]),
            "kernel_s": statistics.median(kernel[name]),
            "min_total_s": min(total[name]),
            "steps": settings.n_steps,
            "status": status[name],
        }
        for name in ctrls
    }


_FIRST_CALL = """
    import json, time
    t0 = time.perf_counter()
    from quadblf import Backstepping, simulate
    t1 = time.perf_counter()
    r = simulate(Backstepping())
    t2 = time.perf_counter()
    print(json.dumps({"import_s": t1 - t0, "first_run_s": t2 - t1, "status": r.status.value}))
"""


def bench_first_call() -> dict[str, dict[str, float]]:
    """A fresh process's first 30-s paper run, with a warm JIT cache and with an empty one."""
    out = {}
    _run_python(_FIRST_CALL)  # make sure the default cache is warm
    wall, res = _run_python(_FIRST_CALL)
    out["warm cache"] = {"process_s": wall, **res}
    with tempfile.TemporaryDirectory() as empty:
        wall, res = _run_python(_FIRST_CALL, env={"NUMBA_CACHE_DIR": empty})
    out["no cache"] = {"process_s": wall, **res}
    return out


_BATCH = """
    import json, os, sys, threading, time
    import numba
    from quadblf import Backstepping, SimSettings
    from quadblf.sim.batch import Run, simulate_batch
    n, duration, threads = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
    page = os.sysconf("SC_PAGE_SIZE")

    def rss():
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * page / 2**20

    settings = SimSettings(duration=duration)
    simulate_batch([Run(Backstepping())] * 2, settings=SimSettings(duration=0.01))  # load kernels
    rss0 = rss()
    peak = [rss0]
    done = threading.Event()

    def sample():
        while not done.wait(0.005):
            peak[0] = max(peak[0], rss())

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    tic = time.perf_counter()
    out = simulate_batch([Run(Backstepping())] * n, settings=settings, threads=threads)
    total = time.perf_counter() - tic
    peak[0] = max(peak[0], rss())
    done.set()
    sampler.join()
    assert out.success.all()
    print(json.dumps({
        "n": n, "threads": threads, "kernel_s": out.wall_time, "total_s": total,
        "drone_steps_per_s": n * settings.n_steps / out.wall_time,
        "rss_before_MB": rss0, "rss_peak_MB": peak[0], "rss_after_MB": rss(),
        "result_MB": out.values.nbytes / 2**20,
    }))
"""


def bench_batch(ns: list[int], threads: list[int], duration: float) -> list[dict[str, Any]]:
    """Batch throughput, each (N, threads) in a fresh process (so the peak RSS is its own)."""
    rows = []
    for n in ns:
        for t in threads:
            code = _BATCH.replace("sys.argv[1]", str(n)).replace("sys.argv[2]", str(duration))
            code = code.replace("sys.argv[3]", str(t))
            _, res = _run_python(code)
            rows.append(res)
    return rows


_INTERPRETED = """
    import json, sys, time
    import numba
    assert numba.config.DISABLE_JIT
    from quadblf import Backstepping, SimSettings, simulate
    settings = SimSettings(duration=float(sys.argv[1]))
    tic = time.perf_counter()
    r = simulate(Backstepping(), settings=settings)
    print(json.dumps({"run_s": time.perf_counter() - tic, "steps": settings.n_steps,
                      "status": r.status.value}))
"""


def bench_interpreted(duration: float) -> dict[str, Any]:
    """The paper run with NUMBA_DISABLE_JIT=1 (the same code, interpreted)."""
    _, res = _run_python(
        _INTERPRETED.replace("sys.argv[1]", str(duration)), env={"NUMBA_DISABLE_JIT": "1"}
    )
    return res


def _rotorpy_python(explicit: str | None, install: bool) -> tuple[str | None, str]:
    """A Python with RotorPy: the option, $QUADBLF_ROTORPY_PYTHON, known venvs, or a new venv."""
    candidates = [explicit, os.environ.get("QUADBLF_ROTORPY_PYTHON")]
    candidates += [str(HERE / ".rotorpy-venv" / "bin" / "python"), "/tmp/rotorpy-venv/bin/python"]
    for c in candidates:
        if not c or not Path(c).exists():
            continue
        probe = subprocess.run([c, "-c", "import rotorpy"], capture_output=True, timeout=120)
        if probe.returncode == 0:
            return c, f"RotorPy found at {c}"
    if not install:
        return None, "RotorPy not found (pass --rotorpy-python, or drop --no-install)"
    venv = HERE / ".rotorpy-venv"
    print(f"installing RotorPy from PyPI into {venv} (once) ...", file=sys.stderr)
    try:
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=600)
        py = str(venv / "bin" / "python")
        subprocess.run(
            [py, "-m", "pip", "install", "-q", "rotorpy"], check=True, timeout=1800,
            stdout=subprocess.DEVNULL,
        )  # fmt: skip
        return py, f"RotorPy installed into {venv}"
    except (subprocess.SubprocessError, OSError) as exc:
        shutil.rmtree(venv, ignore_errors=True)
        return None, f"RotorPy could not be installed ({type(exc).__name__}: {exc})"


def bench_rotorpy(python: str, repeats: int, batched: bool) -> dict[str, Any]:
    """RotorPy's own SE3 benchmark (benchmarks/peers/rotorpy_se3.py) in its environment."""
    cmd = [python, str(HERE / "peers" / "rotorpy_se3.py"), "--repeats", str(repeats)]
    if batched:
        cmd.append("--batched")
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=7200)
    try:
        return json.loads(proc.stdout.strip().splitlines()[-1])
    except (IndexError, json.JSONDecodeError):
        return {"available": False, "reason": f"no result: {proc.stderr[-500:]}"}


def bench_simd() -> dict[str, Any] | None:
    """The vectorisation options (benchmarks/simd_options.py), in a fresh process."""
    script = HERE / "simd_options.py"
    if not script.exists():
        return None
    proc = subprocess.run(
        [sys.executable, str(script), "--json"], capture_output=True, text=True, timeout=3600
    )
    if proc.returncode != 0:
        return {"error": proc.stderr[-1000:]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


# ---------------------------------------------------------------------------
# report
# ---------------------------------------------------------------------------


def _cell(text: str) -> str:
    """A markdown table cell (pipes escaped)."""
    return text.replace("|", "\\|")


def _fmt_rate(v: float) -> str:
    return f"{v:.3g}"


def render(res: dict[str, Any]) -> tuple[str, str]:
    """(plain-text table, markdown document) of the results."""
    m = res["machine"]
    lines: list[tuple[str, str, str]] = []
    single = res["single"]
    bs = single["backstepping"]
    label = f"{bs['steps'] / 1000:g}-s"
    for name, v in single.items():
        lines.append(
            (
                f"warm {label} paper run, {name}",
                f"{1e3 * v['total_s']:.2f} ms (kernel {1e3 * v['kernel_s']:.2f} ms)",
                f"median of {res['repeats']}; fastest {1e3 * v['min_total_s']:.2f} ms; "
                f"{v['steps'] / v['total_s']:.3g} steps/s",
            )
        )
    for name, v in res.get("first_call", {}).items():
        lines.append(
            (
                f"fresh process, first result, {name}",
                f"{v['process_s']:.2f} s",
                f"import {v['import_s']:.2f} s, first run {v['first_run_s']:.2f} s",
            )
        )
    for row in res.get("batch", []):
        lines.append(
            (
                f"batch N = {row['n']:,}, {row['threads']} thread(s)",
                f"{_fmt_rate(row['drone_steps_per_s'])} drone-steps/s",
                f"kernel {row['kernel_s']:.3g} s; memory "
                f"+{row['rss_peak_MB'] - row['rss_before_MB']:.0f} MB at peak over the "
                f"loaded process ({row['rss_before_MB']:.0f} MB)",
            )
        )
    interp = res.get("interpreted")
    if interp:
        rate = interp["steps"] / interp["run_s"]
        ours = bs["steps"] / bs["total_s"]
        lines.append(
            (
                f"{label} paper run, NUMBA_DISABLE_JIT=1 (interpreted)",
                f"{interp['run_s']:.2f} s",
                f"{rate:.3g} steps/s: the compiled run is {ours / rate:.0f}x faster",
            )
        )
    rp = res.get("rotorpy", {})
    if rp.get("available"):
        rps = rp["drone_steps_per_s"]
        ours = bs["steps"] / bs["total_s"]
        lines.append(
            (
                f"RotorPy SE3, {rp['sim_time_s']:g} s at 1 kHz, single drone",
                f"{rp['median_s']:.1f} s ({rps:.3g} drone-steps/s)",
                f"a quadblf paper run (simulate(), backstepping) is {ours / rps:.0f}x faster",
            )
        )
        bt = rp.get("batched", {})
        if bt.get("available"):
            best = max(r["drone_steps_per_s"] for r in res.get("batch", [{"drone_steps_per_s": 0}]))
            lines.append(
                (
                    f"RotorPy batched (torch, {bt['drones']} drones, "
                    f"{bt['torch_threads']} threads)",
                    f"{bt['drone_steps_per_s']:.3g} drone-steps/s",
                    f"quadblf batch is {best / bt['drone_steps_per_s']:.0f}x faster",
                )
            )
    else:
        lines.append(("RotorPy", "skipped", rp.get("reason", "not run")))
    w = [max(len(r[i]) for r in lines) for i in range(3)]
    text = "\n".join(f"{a:<{w[0]}}  {b:>{w[1]}}  {c}" for a, b, c in lines)

    md = [
        "# Performance",
        "",
        "Measured by `quadblf bench` (`benchmarks/suite.py`); regenerate with that command.",
        "Ratios measured in the same run are the figures that count: this machine is",
        "shared and absolute times vary (load average before / after: "
        f"{res['load_before']} / {res['load_after']}).",
        "",
        "## Machine",
        "",
        "| | |",
        "| --- | --- |",
    ]
    for k in (
        "date", "cpu", "simd", "cores", "numba_threads", "threading_layer", "numba_cpu", "os",
        "libc", "python", "numpy", "numba", "llvmlite", "quadblf",
    ):  # fmt: skip
        md.append(f"| {k} | {m.get(k, '')} |")
    md += [
        "",
        "## Results",
        "",
        "Paper scenario (eqs. 48-49, reference jump at t = 3 s), 30 s at dt = 1 ms",
        "(30 000 RK4 steps), every step recorded for single runs; batches keep",
        "per-run metrics only.",
        "",
        "| measurement | value | notes |",
        "| --- | ---: | --- |",
    ]
    md += [f"| {_cell(a)} | {_cell(b)} | {_cell(c)} |" for a, b, c in lines]
    md += ["", "## Targets of issue 6", ""]
    md += _targets(res)
    md += ["", DESIGN.strip().replace("{ablation}", _ablation_phrase(res))]
    simd = res.get("simd")
    if simd:
        md += ["", "## Vectorisation options (`benchmarks/simd_options.py`)", ""]
        md += simd.get("markdown", ["(failed: " + simd.get("error", "?") + ")"])
    md += ["", "## Raw results", "", "```json", json.dumps(res, indent=1, default=str), "```", ""]
    return text, "\n".join(md)


DESIGN = """
## How the kernels are built, and why

**One implementation.** `simulation.run_kernel` integrates one run (RK4, ZOH
control, controller states integrated with the plant, statuses, optional record
and optional online metrics). `simulate()` calls it once; `simulate_batch`
calls it for each run under `numba.prange` (dynamically scheduled chunks of
runs), so a batch reproduces its single runs bit for bit whatever the threads
or chunking (tested), and `NUMBA_DISABLE_JIT=1` runs the same code as Python
with bit-identical results (tested on 4 s of the paper run for every
controller).

**Where the time went** (before: 55-68 ms per paper run). Not the arithmetic:

* numba reference-counts array arguments (two atomic operations each) in calls
  that LLVM does not inline; the plant derivative cost 77 ns instead of 19 ns.
  The hot-path helpers never allocate and are compiled without reference
  counting (`quadblf._compile.jit.kernel`); the RK4 stage functions, which pass a dozen
  arrays and which LLVM found too large to inline, are inlined by numba
  (`inline_kernel`), and the loop works on views of one work array;
* slices (`C[k:k+12]`, `y[:16]`, ...) became tuples or offsets, `np.empty(4)`
  per sample in `actuate` became scalars; the reference is evaluated once for
  RK4 stages 2 and 3 and the record reuses the sample's reference and state;
* the record is signal-major so that `SimResult` arrays are views (the
  per-field strided copies cost 7 ms per run), written through a 256-row
  buffer: writing 74 signals straight into their rows at every step (74 write
  streams, more than the prefetchers follow) doubled the cost of a run. The
  full record (74 signals x 30 001 rows, 18 MB) still costs about 3 ms of a
  10 ms backstepping run; `record_every` reduces it.

**SIMD across drones: measured, not adopted.** The options of the issue are
measured by `benchmarks/simd_options.py` (the section below, with `--simd`).
What decides is the trig ablation there: the same batch with every plant and
control-law `sin`/`cos`/`asin` replaced by a short polynomial (a few
multiply-adds, cheaper than any accurate sin/cos, vectorised or not) is only
{ablation}.
So trig is not what holds the per-drone kernel at about 4e6 drone-steps/s per
core: no faster sin/cos, SVML, libmvec or fdlibm-style, can bring it near 2e7.
That needs the whole step (plant, laws, command filter, online metrics, status
checks) to run in SIMD lanes across drones, i.e. every kernel rewritten
block-wise, with per-lane early exits. Single runs could use
the same code as blocks of one, so one implementation would survive, but it is
a rewrite of every kernel, not done here. The ceiling kernels below show what
it would buy on the issue's PD model: structure-of-arrays blocks with glibc
trig gain about 20 % over one drone at a time, and a vectorised fdlibm-style
sincos (1.3 ulp, within the issue's 2 ulp) about 40 % more. Such a sincos also
differs from glibc in the last bit of 2-25 % of its results; for most runs that
is invisible, but the sensitivity table shows that the adaptive controller with
the paper's gains and a motor lag, or the BLF with a motor lag, are chaotic: a
one-ulp change of the mass moves their state by 6 % to 150 %. Any trig change
would therefore also change some published results (not their agreement between
the compiled and interpreted paths, which share the code). The batch kernel
stays one drone at a time, scaling linearly with the cores.
"""


def _ablation_phrase(res: dict[str, Any]) -> str:
    """'x % faster (a instead of b drone-steps/s on n threads ...)' from the trig ablation."""
    ab = (res.get("simd") or {}).get("trig_ablation")
    if not ab:
        return "a little faster (run `quadblf bench --simd` for the figures)"
    top = max(int(k.split(", ")[1].split()[0]) for k in ab)
    g, p = ab[f"glibc, {top} thread(s)"]["rate"], ab[f"polynomial, {top} thread(s)"]["rate"]
    return (
        f"{100 * (p / g - 1):.0f} % faster ({p:.2g} instead of {g:.2g} drone-steps/s "
        f"on {top} threads, in this run)"
    )


def _targets(res: dict[str, Any]) -> list[str]:
    out = ["| target | measured | met |", "| --- | --- | --- |"]
    worst = max(v["total_s"] for v in res["single"].values())
    each = ", ".join(f"{k} {1e3 * v['total_s']:.1f}" for k, v in res["single"].items())
    out.append(
        f"| warm 30-s paper run, any controller <= 10 ms | slowest {1e3 * worst:.1f} ms "
        f"({each} ms; simulate() end to end) | {'yes' if worst <= 0.010 else 'no'} |"
    )
    top = max((b["threads"] for b in res.get("batch", [])), default=0)
    batch = [r for r in res.get("batch", []) if r["threads"] == top]
    if batch:
        best = max(r["drone_steps_per_s"] for r in batch)
        out.append(
            f"| batch >= 2e7 drone-steps/s (2 threads, backstepping) | {best:.3g} "
            f"| {'yes' if best >= 2e7 else 'no'} |"
        )
    fc = res.get("first_call", {}).get("warm cache")
    if fc:
        out.append(
            f"| fresh process, first result <= 3 s (warm cache) | {fc['process_s']:.2f} s "
            f"| {'yes' if fc['process_s'] <= 3.0 else 'no'} |"
        )
    big = [r for r in res.get("batch", []) if r["n"] >= 10_000]
    if big:
        inc = max(r["rss_peak_MB"] - r["rss_before_MB"] for r in big)
        peak = max(r["rss_peak_MB"] for r in big)
        out.append(
            f"| 10 000-run batch without time series <= 200 MB | +{inc:.0f} MB at peak over "
            f"the loaded process (whose RSS is then {peak:.0f} MB) "
            f"| {'yes' if inc <= 200 else 'no'} |"
        )
    return out


# ---------------------------------------------------------------------------
# main
# ---------------------------------------------------------------------------


_AB_START = "<!-- ab:start -->"
_AB_END = "<!-- ab:end -->"


def _ab(rev: str, smoke: bool) -> dict[str, Any]:
    sys.path.insert(0, str(HERE))
    from ab import bench_ab

    if smoke:
        return bench_ab(rev, rounds=1, per_round=1, duration=1.0)
    return bench_ab(rev)


def _with_ab_section(md: str, ab: dict[str, Any]) -> str:
    """``md`` with its A/B section (between the markers) replaced, or appended."""
    sys.path.insert(0, str(HERE))
    from ab import render_ab

    block = f"{_AB_START}\n{render_ab(ab)}\nLoad average: {_loadavg()}.\n{_AB_END}"
    if _AB_START in md and _AB_END in md:
        head, rest = md.split(_AB_START, 1)
        return head + block + rest.split(_AB_END, 1)[1]
    return md.rstrip() + "\n\n" + block + "\n"


_GPU_START = "<!-- gpu:start -->"
_GPU_END = "<!-- gpu:end -->"


_KEPT_SECTIONS = ("user", "gpu", "cold", "figures", "certify")
"""Marked sections of docs/performance.md written by other scripts or by hand (issue 27's
timings a user can check and the machine of every section; the GPU benchmark's; the
cold-compile measurements; the figures' (issue 27); quadblf certify's timing), carried
over when the suite rewrites the file."""


def _keep_gpu_section(md: str, out: Path) -> str:
    """``md`` with the kept sections (:data:`_KEPT_SECTIONS`) of the file ``out`` carried over."""
    old = out.read_text() if out.is_file() else ""
    for name in _KEPT_SECTIONS:
        start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
        if start not in old or end not in old or start in md:
            continue
        block = start + old.split(start, 1)[1].split(end, 1)[0] + end
        md = md.rstrip() + "\n\n" + block + "\n"
    return md


def _ab_only(rev: str, out: Path, *, smoke: bool) -> int:
    ab = _ab(rev, smoke)
    sys.path.insert(0, str(HERE))
    from ab import render_ab

    print(render_ab(ab))
    md = out.read_text() if out.is_file() else "# Performance\n"
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(_with_ab_section(md, ab))
    tmp.replace(out)
    print(f"wrote the A/B section of {out}")
    return 0


# ---------------------------------------------------------------------------
# Gymnasium environments (issue 15): quadblf's vector env and RotorPy's
# ---------------------------------------------------------------------------

_ENVS = """
    import json, sys, time
    import numpy as np
    from quadblf import SimSettings
    from quadblf.envs import MamboTrackVectorEnv
    sizes = [int(s) for s in "SIZES".split(",")]
    seconds = float("SECONDS")
    out = []
    for action in ("thrust_torques", "residual"):
        for n in sizes:
            env = MamboTrackVectorEnv(n, action=action,
                                      simulation=SimSettings(duration=30.0, controller_rate=100.0))
            env.reset(seed=0)
            rng = np.random.default_rng(0)
            amp = 0.1 if action == "thrust_torques" else 0.2
            env.step(amp * rng.uniform(-1, 1, (n, 4)))  # compiled (or loaded) once
            calls, ended = 0, 0
            tic = time.perf_counter()
            while time.perf_counter() - tic < seconds or calls < 3:
                _, _, term, trunc, _ = env.step(amp * rng.uniform(-1, 1, (n, 4)))
                ended += int(term.sum() + trunc.sum())
                calls += 1
            wall = time.perf_counter() - tic
            out.append({"action": action, "n": n, "calls": calls, "wall_s": wall,
                        "steps_per_s": n * calls / wall, "episodes_ended": ended})
    print(json.dumps({"rows": out}))
"""


def bench_envs(sizes: list[int], seconds: float) -> dict[str, Any]:
    """Steps/s of :class:`quadblf.envs.MamboTrackVectorEnv` (fresh process), 100 Hz agent."""
    code = _ENVS.replace("SIZES", ",".join(map(str, sizes))).replace("SECONDS", str(seconds))
    _, res = _run_python(code)
    return res


def bench_rotorpy_gym(python: str, sizes: list[int], seconds: float) -> dict[str, Any]:
    """Steps/s of RotorPy's ``QuadrotorEnv`` (benchmarks/peers/rotorpy_gym.py)."""
    cmd = [python, str(HERE / "peers" / "rotorpy_gym.py"), "--sizes", ",".join(map(str, sizes)),
           "--seconds", str(seconds)]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=7200)
    try:
        return json.loads(proc.stdout.strip().splitlines()[-1])
    except (IndexError, json.JSONDecodeError):
        return {"available": False, "reason": f"no result: {proc.stderr[-500:]}"}


_ENVS_START = "<!-- envs:start -->"
_ENVS_END = "<!-- envs:end -->"


def render_envs(envs: dict[str, Any], peer: dict[str, Any], machine: dict[str, Any]) -> str:
    """The markdown section of the environment benchmark."""
    lines = [
        "## Gymnasium environments: steps per second",
        "",
        "`quadblf.envs.MamboTrackVectorEnv` (one compiled call steps N drones, numba",
        "`prange`; autoreset included) against RotorPy's batched `QuadrotorEnv`",
        "(PyTorch, CPU), both at a 100 Hz agent, random actions, measured in the same",
        "run (`quadblf bench --envs-only`). quadblf integrates 10 RK4 steps of 1 ms",
        "per agent step (its controller-rate ZOH); RotorPy one RK4 step of 10 ms with",
        "`aero=False`. A drone-step is one agent step of one drone.",
        "",
        "| N | quadblf thrust_torques | quadblf residual (BLF) | RotorPy cmd_ctbm |",
        "| ---: | ---: | ---: | ---: |",
    ]
    rows = envs.get("rows", [])
    peer_rows = {r["n"]: r for r in peer.get("rows", [])} if peer.get("available") else {}
    for n in sorted({r["n"] for r in rows}):
        cells = []
        for action in ("thrust_torques", "residual"):
            hit = [r for r in rows if r["n"] == n and r["action"] == action]
            cells.append(f"{hit[0]['steps_per_s']:,.0f}" if hit else "")
        pr = peer_rows.get(n)
        cells.append(f"{pr['steps_per_s']:,.0f}" if pr else "n/a")
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    if not peer_rows:
        lines += ["", f"RotorPy: {peer.get('reason', 'not measured')}."]
    else:
        lines += ["", f"RotorPy {peer.get('version')} with torch {peer.get('torch')} "
                  f"({peer.get('threads')} threads)."]  # fmt: skip
    lines += [
        "",
        f"Machine: {machine.get('cpu', '?')}; load average before/after: "
        f"{envs.get('load_before')} / {envs.get('load_after')}.",
        "",
        "```json",
        json.dumps({"quadblf": envs, "rotorpy": peer}, indent=1, default=str),
        "```",
    ]
    return "\n".join(lines)


def _with_envs_section(md: str, section: str) -> str:
    block = f"{_ENVS_START}\n{section}\n{_ENVS_END}"
    if _ENVS_START in md and _ENVS_END in md:
        head, rest = md.split(_ENVS_START, 1)
        return head + block + rest.split(_ENVS_END, 1)[1]
    return md.rstrip() + "\n\n" + block + "\n"


def _envs(args: argparse.Namespace, sizes: list[int]) -> dict[str, Any]:
    seconds = 0.2 if args.smoke else 3.0
    res: dict[str, Any] = {"load_before": _loadavg()}
    res.update(bench_envs(sizes, seconds))
    res["load_after"] = _loadavg()
    peer: dict[str, Any] = {"available": False, "reason": "not requested (--no-rotorpy, --smoke)"}
    if not (args.no_rotorpy or args.smoke):
        py = args.rotorpy_python or sys.executable
        probe = subprocess.run([py, "-c", "import rotorpy.learning"], capture_output=True)
        if probe.returncode != 0:
            py, how = _rotorpy_python(args.rotorpy_python, not args.no_install)
            if py is None:
                peer = {"available": False, "reason": how}
        if py is not None:
            print("RotorPy's Gymnasium environment ...", file=sys.stderr)
            peer = bench_rotorpy_gym(py, sizes, seconds)
    return {"quadblf": res, "rotorpy": peer}


def _envs_only(args: argparse.Namespace, sizes: list[int]) -> int:
    out = _envs(args, sizes)
    section = render_envs(out["quadblf"], out["rotorpy"], machine_info())
    print(section)
    md = args.out.read_text() if args.out.is_file() else "# Performance\n"
    tmp = args.out.with_name(args.out.name + ".tmp")
    tmp.write_text(_with_envs_section(md, section))
    tmp.replace(args.out)
    print(f"wrote the environment section of {args.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="quadblf bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "performance.md")
    ap.add_argument("--repeats", type=int, default=21, help="warm single runs per controller")
    ap.add_argument("--sizes", default="1,100,10000", help="batch sizes (comma separated)")
    ap.add_argument("--rotorpy-python", default=None, help="a Python that can import rotorpy")
    ap.add_argument("--rotorpy-repeats", type=int, default=1)
    ap.add_argument("--rotorpy-batched", action="store_true", help="also RotorPy's torch batch")
    ap.add_argument("--no-rotorpy", action="store_true")
    ap.add_argument("--no-install", action="store_true", help="never pip-install RotorPy")
    ap.add_argument("--simd", action="store_true", help="also benchmarks/simd_options.py")
    ap.add_argument(
        "--smoke", action="store_true", help="tiny sizes, to check the command works (seconds)"
    )
    ap.add_argument("--ab", default=None, metavar="REV", help="also time warm runs against REV")
    ap.add_argument(
        "--ab-only",
        action="store_true",
        help="with --ab: only the A/B, written into the A/B section of --out",
    )
    ap.add_argument(
        "--envs-only",
        action="store_true",
        help="only the Gymnasium environments (and RotorPy's), into their section of --out",
    )
    args = ap.parse_args(argv)
    if args.envs_only:
        return _envs_only(args, [1, 4] if args.smoke else [int(x) for x in args.sizes.split(",")])
    if args.ab_only:
        if not args.ab:
            ap.error("--ab-only needs --ab REV")
        return _ab_only(args.ab, args.out, smoke=args.smoke)

    import numba

    smoke = args.smoke
    duration = 1.0 if smoke else 30.0
    sizes = [1, 4] if smoke else [int(s) for s in args.sizes.split(",")]
    threads = sorted({1, numba.config.NUMBA_NUM_THREADS})
    res: dict[str, Any] = {"load_before": _loadavg(), "smoke": smoke}
    res["machine"] = machine_info()
    print("single runs ...", file=sys.stderr)
    res["repeats"] = 1 if smoke else max(5, args.repeats)
    res["single"] = bench_single(res["repeats"], duration)
    if not smoke:
        print("fresh processes ...", file=sys.stderr)
        res["first_call"] = bench_first_call()
    print("batches ...", file=sys.stderr)
    res["batch"] = bench_batch(sizes, threads, duration)
    print("interpreted run ...", file=sys.stderr)
    res["interpreted"] = bench_interpreted(0.2 if smoke else duration)
    if args.no_rotorpy or smoke:
        res["rotorpy"] = {"available": False, "reason": "not requested (--no-rotorpy)"}
    else:
        py, how = _rotorpy_python(args.rotorpy_python, not args.no_install)
        print(how, file=sys.stderr)
        if py is None:
            res["rotorpy"] = {"available": False, "reason": how}
        else:
            print("RotorPy (about a minute per repeat) ...", file=sys.stderr)
            res["rotorpy"] = bench_rotorpy(py, args.rotorpy_repeats, args.rotorpy_batched)
    if args.simd:
        print("vectorisation options ...", file=sys.stderr)
        res["simd"] = bench_simd()
    if args.ab:
        print(f"A/B against {args.ab} ...", file=sys.stderr)
        res["ab"] = _ab(args.ab, smoke)
    print("Gymnasium environments ...", file=sys.stderr)
    res["envs"] = _envs(args, sizes)
    res["load_after"] = _loadavg()
    text, md = render(res)
    md = _with_envs_section(
        md, render_envs(res["envs"]["quadblf"], res["envs"]["rotorpy"], res["machine"])
    )
    if "ab" in res:
        md = _with_ab_section(md, res["ab"])
    md = _keep_gpu_section(md, args.out)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(md)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
