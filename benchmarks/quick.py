"""``quadblf bench --quick``: this machine's figures beside the docs' reference figures.

A minute at most on a warm install (the controllers' simulators already compiled):
the figures a user meets, measured here and now, each printed beside the same
figure measured on the project's reference machine (``benchmarks/quick_reference.json``,
whose machine and load are printed too) and as a ratio. Times are wall seconds;
where a figure runs in a process of its own its CPU seconds (user + system, which
other work on the machine changes far less than wall time) are given as well.

What is measured:

* a warm 30-s paper run per controller (``simulate()`` end to end, median of 5);
* a fresh process's first result with the cache warm, and with an empty
  ``NUMBA_CACHE_DIR`` (one controller compiled from nothing: the cold start);
* the warm ``quadblf simulate --controller blf --trajectory paper``, end to end, with
  its default outputs and with ``--timeseries none``;
* a batch of 100 paper runs, on 1 thread and on all of numba's threads.

``--record`` writes this machine's figures as the new reference (for the project's
maintainers, on the reference machine, quiet).
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
REFERENCE = HERE / "quick_reference.json"

_FIRST = """
    import json, time
    t0 = time.perf_counter()
    from quadblf import BLF, PaperTrajectory, simulate
    t1 = time.perf_counter()
    r = simulate(BLF(), PaperTrajectory())
    print(json.dumps({"import_s": t1 - t0, "run_s": time.perf_counter() - t1,
                      "status": r.status.value}))
"""

_BATCH = """
    import json, numba
    from quadblf import Backstepping, Run, SimSettings, simulate_batch
    simulate_batch([Run(Backstepping())], settings=SimSettings(duration=0.01))  # load
    out = {}
    for t in sorted({1, numba.config.NUMBA_NUM_THREADS}):
        b = simulate_batch([Run(Backstepping())] * 100, threads=t)
        assert b.success.all()
        out[str(t)] = 100 * 30_000 / b.wall_time
    print(json.dumps(out))
"""


def _child(argv: list[str], env: dict[str, str] | None = None) -> tuple[float, float, str]:
    """Run ``argv``; its wall seconds, CPU seconds (user + system) and standard output."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    tic = time.perf_counter()
    proc = subprocess.run(
        argv, env={**os.environ, **(env or {})}, capture_output=True, text=True, timeout=600
    )
    wall = time.perf_counter() - tic
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if proc.returncode not in (0, 3):  # 3: a run that ended early, still a timing
        raise RuntimeError(f"{' '.join(argv[:4])} ... failed:\n{proc.stderr[-2000:]}")
    return wall, cpu, proc.stdout


def _python(code: str, env: dict[str, str] | None = None) -> tuple[float, float, Any]:
    wall, cpu, out = _child([sys.executable, "-c", textwrap.dedent(code)], env)
    return wall, cpu, json.loads(out.strip().splitlines()[-1])


def _warm_runs(repeats: int = 5) -> dict[str, float]:
    """Median wall seconds of a warm 30-s paper run per built-in compiled controller (its
    preset). The host controllers (MPC, CBF filters: 13 s and 1 s a run here, six runs
    each) would take the quick bench past its minute; ``benchmarks/bounds_compute.py``
    measures them, per control call."""
    from quadblf import PaperTrajectory, simulate
    from quadblf.control import registry

    ctrls = {name: registry.make(registry.get(name)) for name in registry.names("compiled")}
    for c in ctrls.values():  # compile or load first: not timed
        simulate(c, PaperTrajectory())
    times: dict[str, list[float]] = {n: [] for n in ctrls}
    for _ in range(repeats):  # in turns: load from other work affects all alike
        for n, c in ctrls.items():
            tic = time.perf_counter()
            simulate(c, PaperTrajectory())
            times[n].append(time.perf_counter() - tic)
    return {n: statistics.median(t) for n, t in times.items()}


def measure() -> dict[str, Any]:
    """The quick figures of this machine (see the module's docstring)."""
    from suite import _loadavg, machine_info  # benchmarks/ is on sys.path (runpy)

    res: dict[str, Any] = {"load_before": _loadavg(), "machine": machine_info()}
    print("warm runs (compiling first where needed, not timed) ...", file=sys.stderr)
    fig: dict[str, dict[str, float]] = {}
    for name, s in _warm_runs().items():
        fig[f"warm 30-s paper run, {name}"] = {"wall_s": s}
    print("fresh processes ...", file=sys.stderr)
    _python(_FIRST)  # the default cache warm
    wall, cpu, _ = _python(_FIRST)
    fig["fresh process, first result, warm cache"] = {"wall_s": wall, "cpu_s": cpu}
    with tempfile.TemporaryDirectory() as empty:
        wall, cpu, _ = _python(_FIRST, env={"NUMBA_CACHE_DIR": empty})
    fig["fresh process, first result, no cache (BLF compiled)"] = {"wall_s": wall, "cpu_s": cpu}
    print("quadblf simulate ...", file=sys.stderr)
    with tempfile.TemporaryDirectory() as out:
        cmd = [sys.executable, "-m", "quadblf", "simulate", "--controller", "blf"]
        cmd += ["--trajectory", "paper", "--out", out]
        _child(cmd)
        for label, extra in (
            ("default outputs", []),
            ("--timeseries none", ["--timeseries", "none"]),
        ):
            w, c = [], []
            for _ in range(3):
                wall, cpu, _ = _child(cmd + extra)
                w.append(wall)
                c.append(cpu)
            fig[f"warm quadblf simulate (paper, blf), {label}"] = {
                "wall_s": statistics.median(w),
                "cpu_s": statistics.median(c),
            }
    print("batch ...", file=sys.stderr)
    _, _, rates = _python(_BATCH)
    for t, rate in rates.items():
        fig[f"batch of 100 paper runs, {t} thread(s)"] = {"drone_steps_per_s": rate}
    res["figures"] = fig
    res["load_after"] = _loadavg()
    return res


def _value(entry: dict[str, float]) -> tuple[float, str, bool]:
    """The figure's main value, its unit, and whether more is better."""
    if "drone_steps_per_s" in entry:
        return entry["drone_steps_per_s"], "drone-steps/s", True
    return entry["wall_s"], "s", False


def _fmt(v: float, unit: str) -> str:
    if unit == "s":
        return f"{v * 1e3:.1f} ms" if v < 1 else f"{v:.2f} s"
    return f"{v:.3g} {unit}"


def render(res: dict[str, Any], ref: dict[str, Any] | None) -> str:
    """The table: each figure here, on the reference machine, and their ratio."""
    m = res["machine"]
    lines = [
        f"this machine: {m['cpu']}, {m['cores']} cores, {m['simd']}; load average "
        f"{res['load_before']} before, {res['load_after']} after",
    ]
    if ref is None:
        lines.append(f"no reference figures ({REFERENCE.name} missing): this machine's only")
    else:
        r = ref["machine"]
        lines.append(
            f"reference:    {r['cpu']}, {r['cores']} cores, {r['simd']}; load average "
            f"{ref['load_before']} before, {ref['load_after']} after; {r['date']}, "
            f"quadblf {r['quadblf']}"
        )
    lines.append(
        "ratio: this machine's time / the reference's (rates: reference / this), "
        "so > 1 means slower here"
    )
    head = f"{'figure':<62} {'here':>14} {'cpu-s':>7} {'reference':>14} {'cpu-s':>7} {'ratio':>6}"
    lines += ["", head, "-" * len(head)]
    for name, entry in res["figures"].items():
        v, unit, more_better = _value(entry)
        cpu = f"{entry['cpu_s']:.2f}" if "cpu_s" in entry else ""
        other = (ref or {}).get("figures", {}).get(name)
        if other is None:
            lines.append(f"{name:<62} {_fmt(v, unit):>14} {cpu:>7} {'-':>14} {'':>7} {'-':>6}")
            continue
        w, _, _ = _value(other)
        ratio = w / v if more_better else v / w
        rcpu = f"{other['cpu_s']:.2f}" if "cpu_s" in other else ""
        lines.append(
            f"{name:<62} {_fmt(v, unit):>14} {cpu:>7} {_fmt(w, unit):>14} {rcpu:>7} {ratio:>6.2f}"
        )
    return "\n".join(lines)


def main(record: bool = False, out: Path | None = None) -> int:
    """Measure, print the table; with ``record``, write the figures as the reference;
    with ``out``, also write them (JSON) there."""
    tic = time.perf_counter()
    res = measure()
    res["seconds"] = time.perf_counter() - tic
    ref = None if record or not REFERENCE.is_file() else json.loads(REFERENCE.read_text())
    print(render(res, ref))
    print(f"\n(measured in {res['seconds']:.0f} s)")
    targets = [REFERENCE] if record else []
    targets += [out] if out is not None else []
    from quadblf.files import write_json

    for path in targets:
        write_json(path, res)  # atomic, as every output of quadblf
        print(f"wrote {path}")
    return 0
