"""Constraint violations of every controller, and Proposition 1 for BLF (docs/blf.md).

Run: python examples/blf_constraints.py   (prints Markdown tables; a few seconds)
"""

import math

from quadblf import BLF, Adaptive, Backstepping, PaperTrajectory, PlantSettings, simulate
from quadblf.control import BLF_MAMBO_GAINS, MAMBO_LIMITS_GAINS
from quadblf.model.constraints import PAPER_CONSTRAINTS, constraint_violations, prop1_bound

AXES = ("phi", "theta", "psi", "z", "x", "y")


def main():
    runs = [
        ("backstepping", Backstepping()),
        ("adaptive (paper gains)", Adaptive(gains="paper")),
        ("adaptive (MAMBO_LIMITS_GAINS)", Adaptive(gains=MAMBO_LIMITS_GAINS)),
        ("BLF (paper gains)", BLF(gains="paper")),
        ("BLF (BLF_MAMBO_GAINS)", BLF(gains=BLF_MAMBO_GAINS)),
    ]
    print(
        "| plant | controller | status | "
        + " | ".join(f"{a}: count / time out (s) / peak" for a in AXES)
        + " |"
    )
    print("|" + "---|" * (3 + len(AXES)))
    blf_runs = []
    for sat in (False, True):
        for name, ctrl in runs:
            r = simulate(ctrl, PaperTrajectory(), plant=PlantSettings(rotor_saturation=sat))
            v = constraint_violations(r, PAPER_CONSTRAINTS)
            cells = [
                f"{v[a]['count']} / {v[a]['time_outside']:.3g} / {v[a]['peak_ratio']:.3g}"
                for a in AXES
            ]
            status = r.status.value + (
                "" if r.success else f" at {r.t_end:.3f} s ({r.event['quantity']})"
            )
            print(
                f"| {'rotor limits' if sat else 'as printed'} | {name} | {status} | "
                + " | ".join(cells)
                + " |"
            )
            if isinstance(ctrl, BLF):
                blf_runs.append((("rotor limits" if sat else "as printed") + ", " + name, r))
    print()
    print(
        "| BLF run | V2(0) | factor sqrt(1-exp(-2 V2(0))) | "
        + " | ".join(f"{a}: bound / observed max abs e" for a in AXES)
        + " |"
    )
    print("|" + "---|" * (3 + len(AXES)))
    for name, r in blf_runs:
        p = prop1_bound(r)
        cells = []
        for a in AXES:
            b = p[a]["bound"][1]
            o = max(abs(x) for x in p[a]["observed"])
            unit = "deg" if a in ("phi", "theta", "psi") else "m"
            f = math.degrees if unit == "deg" else (lambda z: z)
            cells.append(f"{f(b):.3g} / {f(o):.3g} {unit}")
        print(f"| {name} | {p['V2_0']:.3g} | {p['factor']:.6f} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
