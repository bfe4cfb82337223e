"""The vehicle and its world: parameters, dynamics, wind, disturbances, bounds.

Owns the Mambo's parameters (Table I, :mod:`.parameters`), the plant of
eqs. (2)-(4) and the rigid body (:mod:`.dynamics`), wind fields and turbulence
(:mod:`.wind`), measurement noise and wind drag as applied in the time loop
(:mod:`.disturbances`), and the tracking-error bounds (:mod:`.constraints`).

May import: ``quadblf.errors``, ``quadblf._names``, ``quadblf._layout`` and
``quadblf._compile.jit``. Nothing here knows of controllers, references or
simulators.
"""
