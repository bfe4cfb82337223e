"""Compiling ahead: the kernels every controller shares are compiled once, for all of them."""

import json
import os
import subprocess
import sys

import pytest

_GROUPS = """
from quadblf import _warmup
_warmup._compile_group("shared", ["blf"])
_warmup._compile_group("laws", ["blf"])
"""

_CONTROLLER = """
import json
from numba.core import event
from quadblf import _warmup
from quadblf.control import registry
listed = [d for d, _ in _warmup.shared_kernels() + _warmup.law_kernels([registry.get("blf")])]
with event.install_recorder("numba:compile") as rec:
    _warmup.warm_one(registry.get("blf"))
compiled = {ev.data["dispatcher"] for _, ev in rec.buffer if ev.is_start and "dispatcher" in ev.data}
print(json.dumps({
    "again": sorted(d.py_func.__qualname__ for d in compiled.intersection(listed)),
    "loaded": {d.py_func.__qualname__: sum(d.stats.cache_hits.values()) for d in listed},
    "compiled": sorted(d.py_func.__qualname__ for d in compiled),
}))
"""


@pytest.mark.slow
def test_a_controller_compiled_after_the_shared_groups_loads_them_from_the_cache(tmp_path):
    # two processes on one empty cache, as two compiling workers: the second compiles
    # blf's simulator and none of the kernels the first compiled for it (numba's compile
    # events); it loaded every one of them from the first's cache files
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}

    def run(code: str) -> str:
        p = subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600
        )
        assert p.returncode == 0, p.stderr
        return p.stdout

    run(_GROUPS)
    got = json.loads(run(_CONTROLLER).strip().splitlines()[-1])
    assert got["again"] == [], got["again"]  # an argument type the simulator does not use
    assert all(n >= 1 for n in got["loaded"].values()), got["loaded"]
    assert len(got["loaded"]) >= 12
    assert any(q.startswith("_run_loop__blf_") for q in got["compiled"])  # it did compile
