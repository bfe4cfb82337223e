"""Compiling ahead: the kernels every controller shares are compiled once, for all of them."""

import json
import os
import subprocess
import sys

import pytest

_GROUPS = """
from quadblf._compile import warmup as _warmup
_warmup._compile_group("shared", ["blf"])
_warmup._compile_group("laws", ["blf"])
"""

_CONTROLLER = """
import json
from numba.core import event
from quadblf._compile import warmup as _warmup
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


_WARM = """
import json
from quadblf._compile import warmup as _warmup
from quadblf.control import registry
if __name__ == "__main__":
    events = []
    classes = [registry.get(n) for n in ("pid", "se3", "lqr")]
    _warmup.warm(
        classes,
        workers=2,
        report=lambda line: events.append(line.strip()),
        on_idle=lambda: events.append("idle"),
    )
    print(json.dumps(events))
"""


@pytest.mark.slow
def test_a_parallel_warm_up_says_once_when_a_core_is_free(tmp_path):
    # three controllers on two workers, empty cache: on_idle (reproduce starts its figure
    # workers there) comes once, after a controller and before the last
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    script = tmp_path / "warm.py"  # a file: the workers (spawn) import the main module
    script.write_text(_WARM)
    p = subprocess.run(
        [sys.executable, str(script)], env=env, capture_output=True, text=True, timeout=600
    )
    assert p.returncode == 0, p.stderr
    events = json.loads(p.stdout.strip().splitlines()[-1])
    assert sorted(e for e in events if e != "idle") == [
        "compiled lqr",
        "compiled pid",
        "compiled se3",
    ], events
    assert events.count("idle") == 1
    assert 1 <= events.index("idle") < len(events) - 1, events
