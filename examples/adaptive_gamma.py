"""How the adaptation gain gamma trades estimate speed against peak thrust (docs/adaptive.md).

Run: python examples/adaptive_gamma.py   (prints a Markdown table; about 5 s)
"""

import numpy as np

from quadblf import MAMBO, Adaptive, PaperTrajectory, PlantSettings, simulate
from quadblf.control import MAMBO_LIMITS_GAINS
from quadblf.control.adaptive import PARAMETER_NAMES, true_parameters

MISMATCH = {"m": 0.3, "Ix": 0.2, "Iy": -0.2, "Iz": 0.2}


def main():
    true = MAMBO.with_errors(**MISMATCH)
    theta = true_parameters(true)
    print(
        "| gamma | normalize | status | peak U1 (N) | max abs e_z, 20-30 s (m) | "
        "rel. error b_z | rel. error b1 | rel. error b_x | projection clips |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for normalize, gammas in ((True, (0.01, 0.05, 0.2, 1.0)), (False, (0.05, 1.0, 1e4))):
        for g in gammas:
            c = Adaptive(gains=MAMBO_LIMITS_GAINS, gamma=g, normalize=normalize, nominal=MAMBO)
            r = simulate(
                c, PaperTrajectory(), vehicle=true, plant=PlantSettings(rotor_saturation=True)
            )
            est = r.controller_states[-1, 4:]
            err = np.abs(est / theta - 1)
            late = r.t >= 20.0
            ez = np.max(np.abs(r.tracking_error("z")[late])) if late.any() else float("nan")
            j = {n: i for i, n in enumerate(PARAMETER_NAMES)}
            print(
                f"| {g:g} | {normalize} | {r.status.value} | {r.u[:, 0].max():.3f} | {ez:.2g} | "
                f"{err[j['b_z']]:.3g} | {err[j['b1']]:.3g} | {err[j['b_x']]:.3g} | "
                f"{r.projection_clips} |"
            )


if __name__ == "__main__":
    main()
