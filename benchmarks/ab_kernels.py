"""A/B of the batch kernel and the envs' step kernel: two source trees, fresh processes taking turns.

python benchmarks/ab_kernels.py SRC_A SRC_B ROUNDS: each side's per-round timings (best of 5 within a process), medians and fastest; SRC_A, SRC_B are `src` folders (e.g. of `git archive REV src`). One thread (NUMBA_NUM_THREADS=1).
"""

import json
import os
import statistics
import subprocess
import sys

WORKER = r"""
import json, sys, time
import numpy as np
from quadblf import Backstepping, BLF, PaperTrajectory, SimSettings
from quadblf.sim.batch import Run, simulate_batch
from quadblf.envs import MamboTrackVectorEnv
s = SimSettings(duration=5.0)
runs = {"backstepping": [Run(Backstepping(), PaperTrajectory())] * 64,
        "blf": [Run(BLF(gains="paper") if "gains" in BLF.__init__.__code__.co_varnames else BLF(), PaperTrajectory())] * 64}
out = {}
for k, r in runs.items():
    simulate_batch(r[:2], settings=s, threads=1)
    best = 1e9
    for _ in range(5):
        tic = time.perf_counter(); simulate_batch(r, settings=s, threads=1); best = min(best, time.perf_counter() - tic)
    out["batch " + k] = best
env = MamboTrackVectorEnv(256)
env.reset(seed=0)
a = np.zeros((256, 4), dtype=np.float32)
for _ in range(20): env.step(a)
best = 1e9
for _ in range(5):
    tic = time.perf_counter()
    for _ in range(200): env.step(a)
    best = min(best, time.perf_counter() - tic)
out["env step x200 (256 drones)"] = best
print(json.dumps(out))
"""


def run(src):
    env = {**os.environ, "PYTHONPATH": src, "NUMBA_NUM_THREADS": "1"}
    p = subprocess.run(
        [sys.executable, "-c", WORKER], env=env, capture_output=True, text=True, timeout=1800
    )
    if p.returncode:
        raise SystemExit(p.stderr[-3000:])
    return json.loads(p.stdout.strip().splitlines()[-1])


a_src, b_src, rounds = sys.argv[1], sys.argv[2], int(sys.argv[3])
res = {"A": [], "B": []}
for _ in range(rounds):
    res["A"].append(run(a_src))
    res["B"].append(run(b_src))
for k in res["A"][0]:
    A = [r[k] for r in res["A"]]
    B = [r[k] for r in res["B"]]
    print(
        f"{k}: A median {statistics.median(A) * 1e3:.1f} ms, B median {statistics.median(B) * 1e3:.1f} ms, "
        f"B/A {statistics.median(B) / statistics.median(A):.3f}; fastest A {min(A) * 1e3:.1f} B {min(B) * 1e3:.1f} B/A {min(B) / min(A):.3f}"
    )
print(json.dumps(res))
