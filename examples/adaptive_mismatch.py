"""Classical vs adaptive backstepping on the nominal and on a mismatched plant (docs/adaptive.md).

Run: python examples/adaptive_mismatch.py   (prints Markdown tables; about 5 s)
"""

from quadblf import (
    MAMBO,
    Adaptive,
    Backstepping,
    PaperTrajectory,
    PlantSettings,
    SimSettings,
    simulate,
)
from quadblf.control import MAMBO_LIMITS_GAINS
from quadblf.results.metrics import rmse

AXES = ("x", "y", "z", "phi", "theta", "psi")
MISMATCH = {"m": 0.3, "Ix": 0.2, "Iy": -0.2, "Iz": 0.2}


def row(name, result):
    whole = rmse(result)
    cells = [f"{whole[a]:.3g}" for a in AXES]
    if result.success:
        late = rmse(result, window=(20.0, 30.0))
        cells += [f"{late[a]:.3g}" for a in ("x", "z")]
    else:
        cells += [f"ended at {result.t_end:.2f} s"] * 2
    return (
        f"| {name} | {result.status.value} | "
        + " | ".join(cells)
        + f" | {result.u[:, 0].max():.3f} |"
    )


def main():
    true = MAMBO.with_errors(**MISMATCH)
    head = (
        "| run | status | "
        + " | ".join(f"RMSE {a}" for a in AXES)
        + " | RMSE x (20-30 s) | RMSE z (20-30 s) | peak U1 (N) |"
    )
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for plant_name, vehicle in (("nominal", MAMBO), ("mismatched", true)):
        for sat in (False, True):
            plant = PlantSettings(rotor_saturation=sat)
            tag = f"{plant_name}{', rotor limits' if sat else ''}"
            runs = [
                ("backstepping", Backstepping(nominal=MAMBO)),
                ("adaptive, MAMBO_LIMITS_GAINS", Adaptive(gains=MAMBO_LIMITS_GAINS, nominal=MAMBO)),
                ("adaptive, paper gains", Adaptive(gains="paper", nominal=MAMBO)),
            ]
            for name, ctrl in runs:
                r = simulate(
                    ctrl, PaperTrajectory(), vehicle=vehicle, plant=plant, settings=SimSettings()
                )
                print(row(f"{tag}: {name}", r))


if __name__ == "__main__":
    main()
