"""Copy the preset files of an equal-budget tuning into the package's ``tuned`` presets.

    quadblf tune examples/tune_equal_budget.toml --out tune-equal
    python tools/install_tuned_presets.py tune-equal

Each ``tune-equal/NAME.toml`` (as ``quadblf tune`` wrote it) becomes
``src/quadblf/control/tuned/NAME.toml``, read by
:func:`quadblf.control.tuned_presets.tuned_preset`. The files are checked to load as
their controller's gains first; nothing is copied if one does not.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

from quadblf.config import load_preset_file
from quadblf.control import registry

DEST = Path(__file__).resolve().parents[1] / "src" / "quadblf" / "control" / "tuned"


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python tools/install_tuned_presets.py TUNE_OUT_DIR", file=sys.stderr)
        return 2
    src = Path(argv[0])
    files = {}
    for name in registry.names():
        if registry.get(name).kind >= registry.USER_KIND_BASE:
            continue
        f = src / f"{name}.toml"
        if not f.is_file():
            print(f"error: {f} is missing (tune every built-in controller)", file=sys.stderr)
            return 2
        load_preset_file(f, registry.get(name))  # raises on a file of another controller
        files[name] = f
    DEST.mkdir(parents=True, exist_ok=True)
    for name, f in files.items():
        shutil.copyfile(f, DEST / f"{name}.toml")
        print(f"{f} -> {DEST / (name + '.toml')}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
