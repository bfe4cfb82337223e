"""A/B timing of warm single runs: this tree against another git revision, in one run.

``quadblf bench --ab REV`` (``suite.py --ab REV``) exports ``REV`` of this
repository (``git archive``) into a temporary folder and times the warm 30-s
paper run of each controller both revisions have, in fresh processes that take
turns (A, B, A, B, ...), each process warming its kernels first. The machine
is shared: only the ratio, measured in the same run, is reported.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import textwrap
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
REPO = HERE.parent

# the controllers both sides have (the paper's three); names as in the suite's table
_WORKER = """
    import json, sys, time
    from quadblf import SimSettings, simulate
    from quadblf.control import BLF, MAMBO_LIMITS_GAINS, Adaptive, AdaptiveGains, BLFGains
    from quadblf.control import Backstepping
    ctrls = {
        "backstepping": Backstepping(),
        "adaptive (paper gains)": Adaptive(gains=AdaptiveGains()),
        "adaptive (MAMBO_LIMITS_GAINS)": Adaptive(gains=MAMBO_LIMITS_GAINS),
        "BLF": BLF(gains=BLFGains()),  # the paper's gains, on every revision
    }
    settings = SimSettings(duration=float(sys.argv[1]))
    n = int(sys.argv[2])
    for c in ctrls.values():
        simulate(c, settings=settings)
    out = {k: [] for k in ctrls}
    for _ in range(n):
        for k, c in ctrls.items():
            tic = time.perf_counter()
            r = simulate(c, settings=settings)
            out[k].append([time.perf_counter() - tic, r.wall_time])
            del r  # a kept result (its 17 MB record) makes the next run fault in fresh pages
    print(json.dumps(out))
"""


def export(sha: str) -> Path:
    """``git archive`` of commit ``sha`` unpacked in ``benchmarks/.ab-<sha>`` (kept, so that
    its numba cache survives between benchmark runs); returns the tree's root."""
    root = HERE / f".ab-{sha}"
    if (root / "src" / "quadblf").is_dir():
        return root
    with tempfile.TemporaryDirectory(dir=HERE) as tmp:
        tar = Path(tmp) / "tree.tar"
        with open(tar, "wb") as f:
            subprocess.run(["git", "-C", str(REPO), "archive", sha], stdout=f, check=True)
        tree = Path(tmp) / "tree"
        with tarfile.open(tar) as t:
            t.extractall(tree, filter="data")
        tree.replace(root)
    return root


def _run(src: Path, duration: float, n: int) -> dict[str, list[list[float]]]:
    env = {**os.environ, "PYTHONPATH": str(src)}
    out = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(_WORKER), str(duration), str(n)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        cwd=src.parent,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def bench_ab(rev: str, *, rounds: int = 10, per_round: int = 8, duration: float = 30.0) -> dict:
    """Median warm run times of this tree (B) and of ``rev`` (A), alternating processes."""
    sha = subprocess.run(
        ["git", "-C", str(REPO), "rev-parse", rev], capture_output=True, text=True, check=True
    ).stdout.strip()
    rev_name = sha[:7]
    a_src = export(sha) / "src"
    b_src = REPO / "src"
    _run(a_src, 1.0, 1)  # compile (or load) both sides' kernels, not timed
    _run(b_src, 1.0, 1)
    a: dict[str, list[list[float]]] = {}
    b: dict[str, list[list[float]]] = {}
    for _ in range(rounds):
        for side, src in ((a, a_src), (b, b_src)):
            for k, v in _run(src, duration, per_round).items():
                side.setdefault(k, []).extend(v)
    rows = {}
    for k in a:
        if k not in b:
            continue
        ta = statistics.median(x[0] for x in a[k])
        tb = statistics.median(x[0] for x in b[k])
        ka = statistics.median(x[1] for x in a[k])
        kb = statistics.median(x[1] for x in b[k])
        fa = min(x[1] for x in a[k])
        fb = min(x[1] for x in b[k])
        rows[k] = {
            "a_s": ta,
            "b_s": tb,
            "ratio": tb / ta,
            "a_kernel_s": ka,
            "b_kernel_s": kb,
            "a_fastest_s": fa,
            "b_fastest_s": fb,
            "fastest_ratio": fb / fa,
        }
    return {"rev": rev, "rev_short": rev_name, "n": rounds * per_round, "rows": rows}


def render_ab(ab: dict[str, Any]) -> str:
    """The markdown section of an A/B result."""
    lines = [
        f"## A/B: this tree against `{ab['rev']}` ({ab['rev_short']})",
        "",
        f"Warm 30-s paper runs, median of {ab['n']} per controller and side, in fresh "
        "processes taking turns (`quadblf bench --ab REV`, `benchmarks/ab.py`). On a shared "
        "machine the medians move with the load (compare them with the fastest runs); the "
        "fastest kernel of each side is the steadier comparison of the code.",
        "",
        "| controller | A: `" + ab["rev_short"] + "` median (ms) | B: this tree median (ms) "
        "| B / A | kernel A (ms) | kernel B (ms) | fastest kernel A (ms) | fastest kernel B (ms) "
        "| B / A, fastest |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for k, r in ab["rows"].items():
        lines.append(
            f"| {k} | {1e3 * r['a_s']:.2f} | {1e3 * r['b_s']:.2f} | {r['ratio']:.3f} "
            f"| {1e3 * r['a_kernel_s']:.2f} | {1e3 * r['b_kernel_s']:.2f} "
            f"| {1e3 * r['a_fastest_s']:.2f} | {1e3 * r['b_fastest_s']:.2f} "
            f"| {r['fastest_ratio']:.3f} |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    res = bench_ab(sys.argv[1] if len(sys.argv) > 1 else "HEAD~1")
    print(render_ab(res))
