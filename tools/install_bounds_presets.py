"""Copy the presets of the bounds section's equal-budget tuning into the package.

    quadblf tune examples/tune_bounds.toml --out tune-bounds
    quadblf tune examples/tune_bounds_cbf_pid.toml --out tune-bounds-pid
    python tools/install_bounds_presets.py tune-bounds tune-bounds-pid

``tune-bounds/{blf,mpc,cbf,backstepping,pid}.toml`` and ``tune-bounds-pid/cbf.toml`` (as
``quadblf tune`` wrote them) become ``src/quadblf/experiments/bounds_tuned/METHOD.toml``
(``cbf-backstepping.toml``, ``cbf-pid.toml`` for the filters), which the study's section
"Keeping inside the bounds" flies (:func:`quadblf.experiments.bounds_study.tuned_gains`).
Every file is checked to load as its controller's gains first; nothing is copied if one
does not.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

from quadblf.config import load_preset_file
from quadblf.control import registry
from quadblf.experiments.bounds_study import METHODS, tuned_file_name

DEST = Path(__file__).resolve().parents[1] / "src" / "quadblf" / "experiments" / "bounds_tuned"


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(
            "usage: python tools/install_bounds_presets.py TUNE_BOUNDS_DIR TUNE_BOUNDS_PID_DIR",
            file=sys.stderr,
        )
        return 2
    main_dir, pid_dir = (Path(a) for a in argv)
    files = {}
    for method in METHODS:
        if method == "cbf (pid)":
            f = pid_dir / "cbf.toml"
        elif method == "cbf (backstepping)":
            f = main_dir / "cbf.toml"
        else:
            f = main_dir / f"{method}.toml"
        if not f.is_file():
            print(f"error: {f} is missing", file=sys.stderr)
            return 2
        name = "cbf" if method.startswith("cbf") else method
        load_preset_file(f, registry.get(name))  # raises on a file of another controller
        files[method] = f
    DEST.mkdir(parents=True, exist_ok=True)
    for method, f in files.items():
        target = DEST / tuned_file_name(method)
        shutil.copyfile(f, target)
        print(f"{f} -> {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
