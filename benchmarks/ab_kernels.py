"""A/B of the batch kernel and the environments' step kernel: two source trees, taking turns.

::

    git archive REV src | tar -x -C /tmp/old
    python benchmarks/ab_kernels.py /tmp/old/src src 8      # one thread
    python benchmarks/ab_kernels.py /tmp/old/src src 8 2    # two (the batch's and the env's)

Each round starts a fresh process per side (A, then B) with ``PYTHONPATH`` set to
that side's ``src`` and one numba thread (or the number given after the rounds);
each process warms its kernels, then times the best of 5 of: a 64-run batch of
5-s paper runs (backstepping, and BLF with the paper's gains) and 200 steps of
``MamboTrackVectorEnv(256)``. Prints each kernel's medians and fastest over the
rounds, and their ratios B / A.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys

WORKER = r"""
import json, time
import numba
import numpy as np
from quadblf import BLF, Backstepping, PaperTrajectory, SimSettings
from quadblf.control import BLFGains
from quadblf.sim.batch import Run, simulate_batch
from quadblf.envs import MamboTrackVectorEnv

def best_of(fn, n=5):
    best = 1e9
    for _ in range(n):
        tic = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - tic)
    return best

s = SimSettings(duration=5.0)
ctrls = {"backstepping": Backstepping(), "blf (paper gains)": BLF(gains=BLFGains())}
out = {}
t = numba.config.NUMBA_NUM_THREADS
for k, c in ctrls.items():
    runs = [Run(c, PaperTrajectory())] * 64
    simulate_batch(runs[:2], settings=s, threads=t)
    out[f"batch {k} ({t} thread(s))"] = best_of(lambda: simulate_batch(runs, settings=s, threads=t))
env = MamboTrackVectorEnv(256)
env.reset(seed=0)
a = np.zeros((256, 4), dtype=np.float32)
for _ in range(20):
    env.step(a)
out["env step x200 (256 drones)"] = best_of(lambda: [env.step(a) for _ in range(200)])
print(json.dumps(out))
"""


def run(src: str, threads: int = 1) -> dict[str, float]:
    """One worker process on the source tree ``src`` with ``threads`` threads; its timings (s)."""
    env = {**os.environ, "PYTHONPATH": src, "NUMBA_NUM_THREADS": str(threads)}
    cmd = [sys.executable, "-c", WORKER]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=1800)
    if p.returncode:
        raise SystemExit(p.stderr[-3000:])
    return json.loads(p.stdout.strip().splitlines()[-1])


def main() -> None:
    a_src, b_src, rounds = sys.argv[1], sys.argv[2], int(sys.argv[3])
    threads = int(sys.argv[4]) if len(sys.argv) > 4 else 1
    res: dict[str, list[dict[str, float]]] = {"A": [], "B": []}
    for _ in range(rounds):
        res["A"].append(run(a_src, threads))
        res["B"].append(run(b_src, threads))
    for k in res["A"][0]:
        a = [r[k] for r in res["A"]]
        b = [r[k] for r in res["B"]]
        ma, mb = statistics.median(a), statistics.median(b)
        print(
            f"{k}: medians A {ma * 1e3:.1f} ms, B {mb * 1e3:.1f} ms, B/A {mb / ma:.3f}; "
            f"fastest A {min(a) * 1e3:.1f} ms, B {min(b) * 1e3:.1f} ms, B/A {min(b) / min(a):.3f}"
        )
    print(json.dumps(res))


if __name__ == "__main__":
    main()
