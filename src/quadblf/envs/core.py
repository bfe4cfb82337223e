"""Settings of the environments and the engine that steps N drones (shared by both envs)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numba
import numpy as np

from .. import _layout as L
from .._compile.cache import compiled
from .._compile.specialize import instantiate, law_tag
from .._names import AXES, STATE_NAMES
from ..budget import check_memory
from ..control import BLF
from ..control import dispatch as _dispatch
from ..control.base import Controller
from ..control.registry import check_registered, require_compiled
from ..errors import ConfigError, check_array, check_choice, check_finite, check_positive
from ..model.constraints import PAPER_CONSTRAINTS, Constraints
from ..model.disturbances import WIND_DT
from ..model.dynamics import PlantSettings, pack_plant
from ..model.parameters import MAMBO, VehicleParams
from ..model.wind import WindModel
from ..references import PaperTrajectory, Reference, reference_sampler, reference_tag, run_start
from ..references import check_registered as check_reference
from ..results import table as MT
from ..results.online import ring_size
from ..results.status import STATUS_OF_CODE, Status, event_quantity, status_message
from ..sim.settings import SimSettings
from ..sim.single import _check_wind
from . import _kernel as K

__all__ = ["EnvSettings", "RewardWeights", "ACTION_MODES", "Engine"]

ACTION_MODES = ("thrust_torques", "rotor", "residual")
_MODE_CODE = {"thrust_torques": K.MODE_THRUST, "rotor": K.MODE_ROTOR, "residual": K.MODE_RESIDUAL}


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward ``alive - cost`` (per step).

    ``cost = position |e_xyz|^2 + velocity |e_vxyz|^2 + attitude (e_phi^2 + e_theta^2)
    + yaw e_psi^2 + effort sum(((U - U_nom) / U_scale)^2)``, errors of the
    true state after the step (m, m/s, rad); ``U_nom`` is the hover input
    (direct modes) or the controller's command (residual mode).
    """

    alive: float = 1.0
    position: float = 1.0
    velocity: float = 0.1
    attitude: float = 0.1
    yaw: float = 0.1
    effort: float = 0.01

    def __post_init__(self) -> None:
        for name in ("position", "velocity", "attitude", "yaw", "effort"):
            check_positive(f"reward.{name}", getattr(self, name), allow_zero=True)
        if not math.isfinite(self.alive):
            raise ConfigError("reward.alive", self.alive, "a finite number")

    def as_array(self) -> np.ndarray:
        return np.array(
            [self.alive, self.position, self.velocity, self.attitude, self.yaw, self.effort]
        )


def _state_vector(name: str, value: Any, *, allow_negative: bool) -> tuple[float, ...]:
    """12 values in paper-state order from a mapping by state name or a sequence."""
    if isinstance(value, Mapping):
        out = [0.0] * L.NX
        for key, v in value.items():
            if key not in STATE_NAMES:
                raise ConfigError(f"{name}.{key}", v, "a state among " + ", ".join(STATE_NAMES))
            out[STATE_NAMES.index(key)] = check_finite(f"{name}.{key}", v)
    else:
        # real numbers only: "0.5", True and complex values are refused, not converted
        allowed = "12 real numbers (paper-state order) or a table by state name"
        out = [float(v) for v in check_array(name, value, (L.NX,), finite=False, what=allowed)]
    for i, v in enumerate(out):
        if not math.isfinite(v) or (not allow_negative and v < 0.0):
            allowed = "a finite number" + ("" if allow_negative else " >= 0")
            raise ConfigError(f"{name}.{STATE_NAMES[i]}", v, allowed)
    return tuple(out)


@dataclass(frozen=True)
class EnvSettings:
    """Everything that defines a quadblf tracking task.

    Parameters
    ----------
    action : {"residual", "thrust_torques", "rotor"}
        What the agent's action ``a`` in ``[-1, 1]^4`` sets, at each
        controller sample (``simulation.controller_rate``):

        * ``"thrust_torques"``: ``U1 = m g (1 + a1)``, ``U2..U4 = a U_max``
          (the largest torques the rotor range allows about each axis);
        * ``"rotor"``: normalised rotor commands, ``omega_i^2`` linear in
          ``a_i`` from ``omega_min^2`` (-1) to ``omega_max^2`` (+1) (the
          Mambo's own command is linear in ``omega^2``), mixed by eq. (3);
        * ``"residual"`` (default): the command of ``controller`` plus
          ``residual_scale * a * (m g, U2_max, U3_max, U4_max)``.
    controller : Controller, optional
        Any registered controller (the residual's base). Default
        :class:`~quadblf.control.BLF`. Unused in the direct modes.
    residual_scale : float
        Size of the residual relative to hover thrust and the torque ranges.
    reference : Reference
        The trajectory to track; default the paper's (eqs. 48-49).
    vehicle, plant
        True vehicle and plant model (rotor limits and saturation, motor lag,
        drag, measurement noise: :class:`~quadblf.model.dynamics.PlantSettings`).
    simulation : SimSettings
        Step, controller (= agent) rate, episode length (truncation), tilt
        limit (termination). Default 30 s at 1 ms, agent at 100 Hz.
    constraints : Constraints, optional
        Bounds measured in ``info`` and, with ``terminate_on_barrier``, the
        barrier whose crossing terminates an episode. Default: the BLF's own
        (residual on a BLF), else the paper's.
    terminate_on_barrier : bool
        End an episode when an error reaches its bound. Default True.
    x0, x0_spread : 12 values or a table by state name
        Initial paper-form state; each episode starts at ``x0 + U(-spread,
        spread)`` drawn from the environment's generator. ``x0`` may also name
        a start rule of :func:`~quadblf.references.start_rule` (``"auto"``,
        ``"origin"``, ``"reference"``; ``"auto"`` starts where
        :func:`~quadblf.simulate` does). Default: on the reference at t = 0
        (``"reference"``, for every reference, the paper's included: an agent
        learns to track from the reference, not to fly the paper's 1 m climb
        from the origin first; a horizontal offset at t = 0 makes the BLF
        command more tilt than its attitude barrier admits), 0.1 m spread in z.
    wind : WindModel or (n, 3) array, optional
        A :class:`~quadblf.model.wind.WindModel` (sampled afresh each episode from
        the environment's generator) or fixed samples every ``wind_dt`` s.
        Needs ``plant.drag_area > 0``.
    reward : RewardWeights
    tol : float
        Convergence tolerance (m) of the episode metrics.
    """

    action: Literal["thrust_torques", "rotor", "residual"] = "residual"
    controller: Controller | None = None
    residual_scale: float = 0.2
    reference: Reference = field(default_factory=PaperTrajectory)
    vehicle: VehicleParams = MAMBO
    plant: PlantSettings = field(default_factory=PlantSettings)
    simulation: SimSettings = field(
        default_factory=lambda: SimSettings(duration=30.0, dt=1e-3, controller_rate=100.0)
    )
    constraints: Constraints | None = None
    terminate_on_barrier: bool = True
    x0: Any = None
    x0_spread: Any = field(default_factory=lambda: {"z": 0.1})
    wind: Any = None
    wind_dt: float = WIND_DT
    reward: RewardWeights = field(default_factory=RewardWeights)
    tol: float = 0.05

    def __post_init__(self) -> None:
        check_choice("env.action", self.action, ACTION_MODES)
        for name, cls in (
            ("reference", Reference),
            ("vehicle", VehicleParams),
            ("plant", PlantSettings),
            ("simulation", SimSettings),
            ("reward", RewardWeights),
        ):
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f"env.{name}", getattr(self, name), f"a {cls.__name__}")
        check_reference(self.reference, field="env.reference")
        if self.controller is None and self.action == "residual":
            object.__setattr__(self, "controller", BLF())
        if self.controller is not None:
            if not isinstance(self.controller, Controller):
                raise ConfigError("env.controller", self.controller, "a registered Controller")
            check_registered(self.controller)
            require_compiled(self.controller, "the environments", field="env.controller")
        check_positive("env.residual_scale", self.residual_scale)
        if self.constraints is not None and not isinstance(self.constraints, Constraints):
            raise ConfigError("env.constraints", self.constraints, "a Constraints or None")
        if not isinstance(self.terminate_on_barrier, bool):
            raise ConfigError("env.terminate_on_barrier", self.terminate_on_barrier, "true/false")
        if self.x0 is None or isinstance(self.x0, str):  # simulate()'s rule, by name
            rule = "reference" if self.x0 is None else self.x0
            x0 = tuple(float(v) for v in run_start(self.reference, rule, field="env.x0")[1])
        else:
            x0 = _state_vector("env.x0", self.x0, allow_negative=True)
        spread = _state_vector("env.x0_spread", self.x0_spread, allow_negative=False)
        object.__setattr__(self, "x0", x0)
        object.__setattr__(self, "x0_spread", spread)
        tilt = self.simulation.tilt_limit
        for i in (0, 2):
            if abs(x0[i]) + spread[i] >= tilt:
                raise ConfigError(
                    f"env.x0.{STATE_NAMES[i]}", x0[i], f"|x0| + spread < tilt_limit = {tilt:.4g}"
                )
        if self.wind is not None and not isinstance(self.wind, WindModel):
            _check_wind(self.wind, self.wind_dt, self.plant)
        elif self.wind is not None:
            _check_wind(np.zeros((1, 3)), self.wind_dt, self.plant)
        check_positive("env.tol", self.tol, "m")
        self._check_start_box()

    @property
    def bounds(self) -> Constraints:
        """The constraints measured (and, by default, terminating)."""
        if self.constraints is not None:
            return self.constraints
        if isinstance(self.controller, BLF) and self.action == "residual":
            return self.controller.constraints
        return PAPER_CONSTRAINTS

    def _check_start_box(self) -> None:
        """Refuse a start box whose corners lie outside the constraints (psi, z, x, y)."""
        if not self.terminate_on_barrier:
            return
        b = self.bounds.bounds()
        r = self.reference.evaluate(0.0)
        p = r.position[0]
        desired = {"psi": float(r.yaw[0]), "z": float(p[2]), "x": float(p[0]), "y": float(p[1])}
        for a, ref in desired.items():
            j = STATE_NAMES.index(a)
            lo = self.x0[j] - self.x0_spread[j] - ref
            hi = self.x0[j] + self.x0_spread[j] - ref
            i = AXES.index(a)
            if lo <= b[i, 0] or hi >= b[i, 1]:
                raise ConfigError(
                    f"env.x0.{a}",
                    self.x0[j],
                    f"a start box whose {a} error lies inside the constraints "
                    f"({b[i, 0]:.4g}, {b[i, 1]:.4g})",
                )


_EPISODE_SO_FAR = tuple(MT.metric(n) for n in ("violations", "time_outside", "peak_ratio"))
"""The per-axis metrics an env's ``info`` carries so far in the episode."""


def _per_axis(m: MT.Metric, met: np.ndarray) -> dict[str, float | int]:
    """One per-axis metric of a metric vector by axis (counts as int)."""
    assert m.slot is not None
    v = met[m.slot : m.slot + 6]
    return {a: (int(x) if m.kind == "count" else float(x)) for a, x in zip(AXES, v, strict=True)}


DRONES_PER_THREAD = 256
"""A call uses one thread per this many drones (at most numba's thread count): with
fewer, waking the thread pool costs more than the work (0.06 ms a step of one drone
on one thread, 1 to 20 ms on two threads of a loaded 2-core machine)."""


def _threads(n_active: int) -> int:
    return max(1, min(numba.get_num_threads(), n_active // DRONES_PER_THREAD))


def environment_kernels(
    controller: Controller | None, reference: Reference | None = None
) -> dict[str, Any]:
    """The step and reset kernels bound to a controller's law (None: the direct modes)
    and, for a reference from outside the package, to its ``eval``."""
    ref = None if reference is None or reference_tag(reference) == "" else type(reference)
    if controller is None:
        tag = law_tag("direct", ()) if ref is None else law_tag(f"direct__{ref.name}", (ref.eval,))
        kernels = None
    else:
        kernels = type(controller).kernels(ref)
        tag = kernels.tag
    return compiled((__name__, tag), lambda: _make_environment_kernels(kernels, ref, tag))


def _make_environment_kernels(
    kernels: _dispatch.Kernels | None, reference: type[Reference] | None, tag: str
) -> dict[str, Any]:
    """The copies :func:`environment_kernels` keeps (the RK4 step, then the env's kernels)."""
    from ..sim import kernel as time_loop

    if kernels is None:
        ev, co = _dispatch.controller_eval, _dispatch.controller_constrain
        st = _dispatch.controller_start
        # the direct modes start no controller: its start (which evaluates the reference
        # too) is never called, and keeps the templates' reference_kernel
        ref = {} if reference is None else {"reference_kernel": reference_sampler(reference)}
    else:
        ev, co, st = kernels.eval, kernels.constrain, kernels.start
        ref = time_loop.reference_override(kernels)
    sim = instantiate(
        vars(time_loop),
        ("_stage", "_rk4_step"),
        {"controller_eval": ev, "controller_constrain": co, **ref},
        tag,
    )
    return instantiate(
        vars(K),
        ("_observe", "_reset_one", "reset_kernel", "_integrate", "_step_one", "step_kernel"),
        {
            "_rk4_step": sim["_rk4_step"],
            "controller_eval": ev,
            "controller_constrain": co,
            "controller_start": st,
            **ref,
        },
        tag,
    )


def _action_maps(s: EnvSettings) -> tuple[np.ndarray, np.ndarray]:
    """``amap`` (offset, scale of the action) and ``un`` (nominal input, input scale)."""
    v = s.vehicle
    wmin2, wmax2 = v.omega_min**2, v.omega_max**2
    hover = v.m * v.g
    span = wmax2 - wmin2
    u_scale = np.array([hover, v.l * v.b * span, v.l * v.b * span, 2.0 * v.d * span])
    un = np.array([[hover, 0.0, 0.0, 0.0], u_scale])
    amap = np.zeros((2, 4))
    if s.action == "thrust_torques":
        amap[0] = un[0]
        amap[1] = u_scale
    elif s.action == "rotor":
        amap[0] = 0.5 * (wmin2 + wmax2)
        amap[1] = 0.5 * span
    else:
        amap[1] = s.residual_scale * u_scale
    return amap, un


BYTES_PER_DRONE_OBJECTS = 4000
"""What a drone holds beside the engine's arrays: its own ``numpy.random.Generator`` (the
vector env keeps one each) and its rows of Gymnasium's batched spaces and answers. With
it :func:`fleet_bytes` gives 12.8 kB a drone; 50,000 drones measured 12.4 kB each (peak
RSS after a reset and a step)."""


def fleet_bytes(s: EnvSettings, n: int) -> float:
    """The bytes :class:`Engine` allocates for ``n`` drones (its arrays, each drone's
    Python objects and, with a :class:`~quadblf.model.wind.WindModel`, its wind samples)."""
    per_drone = (
        L.NP + L.NXP + L.NXC_MAX + K.NS + K.NI + K.NK * K.K_WIDTH + MT.NM + L.NA
        + 2 * ring_size(0.0, s.simulation.dt) + K.NOBS + 12 + K.NF + K.NO + L.NX + 4 + 1
    )  # fmt: skip
    if isinstance(s.wind, WindModel):
        t_final = s.simulation.n_steps * s.simulation.dt
        per_drone += 3 * (int(math.ceil(t_final / s.wind_dt)) + 2)
    return float(n) * (8.0 * per_drone + BYTES_PER_DRONE_OBJECTS)


class Engine:
    """N drones of one task, stepped by one compiled call (the state behind both envs).

    Parameters
    ----------
    settings : EnvSettings
    n : int
        Number of drones.
    """

    def __init__(self, settings: EnvSettings, n: int) -> None:
        if not isinstance(settings, EnvSettings):
            raise ConfigError("settings", settings, "an EnvSettings")
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise ConfigError("num_envs", n, "an integer >= 1")
        n = int(n)
        # before any array is allocated or kernel compiled: 10**12 drones was a MemoryError
        check_memory(
            "num_envs",
            n,
            fleet_bytes(settings, n),
            what=f"a fleet of {n} drones",
            fix="fewer drones (or several processes)",
        )
        self.settings = s = settings
        self.n = n
        self.mode = _MODE_CODE[s.action]
        self.residual = s.action == "residual"
        ctrl = s.controller if self.residual else None
        self.kernels = environment_kernels(ctrl, s.reference)
        P = pack_plant(s.vehicle, s.plant)
        if s.wind is not None:
            P[L.P_WDT] = s.wind_dt
        self.P = np.repeat(P[None, :], n, axis=0)
        self.C = ctrl.pack(s.vehicle) if ctrl is not None else np.zeros(L.NC)
        self.nxc = int(self.C[L.C_NXC])
        self.extra = np.zeros(L.NXC_MAX - L.NXC_FILTER)
        if ctrl is not None:
            ex = ctrl.extra_initial_state(s.vehicle)
            self.extra[: ex.size] = ex
        self.R = s.reference.pack()
        self.dt = s.simulation.dt
        self.n_sub = s.simulation.control_every
        self.n_steps = s.simulation.n_steps
        self.t_final = self.n_steps * self.dt
        self.bounds = np.ascontiguousarray(s.bounds.bounds().T.reshape(12))
        self.constraint_bounds = s.bounds
        self.amap, self.un = _action_maps(s)
        self.rw = s.reward.as_array()
        self.x0 = np.array(s.x0)
        self.spread = np.array(s.x0_spread)
        if s.wind is None:
            self.WIND = np.zeros((1, 1, 3))
        elif isinstance(s.wind, WindModel):
            n_w = int(math.ceil(self.t_final / s.wind_dt)) + 2
            self.wind_t = np.arange(n_w) * s.wind_dt
            self.WIND = np.zeros((n, n_w, 3))
        else:
            self.WIND = np.ascontiguousarray(np.asarray(s.wind, dtype=float))[None]
        self.Y = np.zeros((n, L.NXP + L.NXC_MAX))
        self.S = np.zeros((n, K.NS))
        self.I = np.zeros((n, K.NI), dtype=np.int64)
        self.WK = np.zeros((n, K.NK, K.K_WIDTH))
        self.MET = np.zeros((n, MT.NM))
        self.ACC = np.zeros((n, L.NA))
        self.RING = np.zeros((n, 2, ring_size(0.0, self.dt)))
        self.OBS = np.zeros((n, K.NOBS))
        self.EV = np.zeros((n, 12))
        self.F = np.zeros((n, K.NF))
        self.O = np.zeros((n, K.NO), dtype=np.int64)
        self.X0 = np.zeros((n, L.NX))
        self.A = np.zeros((n, 4))
        self.all = np.arange(n, dtype=np.int64)
        # the kernels' bundles (sim.bundles, envs._kernel), of the arrays above
        self.fleet = K.Fleet(
            self.P, self.WIND, self.Y, self.S, self.I, self.WK, self.MET, self.ACC, self.RING
        )
        self.task = K.Task(self.C, self.R, self.bounds, self.amap, self.un, self.rw)
        sim = s.simulation
        self.rules = K.Rules(
            int(self.mode), int(self.n_sub), int(self.n_steps), float(self.dt),
            float(sim.tilt_limit), bool(s.terminate_on_barrier), float(s.tol),
        )  # fmt: skip
        self.answers = K.Answers(self.OBS, self.EV, self.F, self.O)

    # -- episodes ---------------------------------------------------------------
    def reset(
        self,
        index: np.ndarray,
        rngs: list[np.random.Generator],
        x0: np.ndarray | None = None,
    ) -> None:
        """Start new episodes of drones ``index``, each drawing from its generator.

        ``x0`` (12,): start there instead of at the drawn state (the draws are
        made all the same, so the generator advances alike).
        """
        s = self.settings
        for i in index:
            rng = rngs[i]
            self.X0[i] = self.x0 + rng.uniform(-1.0, 1.0, L.NX) * self.spread
            if x0 is not None:
                self.X0[i] = x0
            self.P[i, L.P_NSEED] = float(rng.integers(0, 2**52)) if s.plant.noise_std else 0.0
            if isinstance(s.wind, WindModel):
                self.WIND[i] = s.wind.sample(self.wind_t, seed=rng)
        self._call(
            "reset_kernel", index.size,
            self.fleet, self.task, self.rules, self.X0, self.extra, self.answers, index,
        )  # fmt: skip
        bad = index[self.O[index, K.O_STATUS] != K.RUNNING]
        if bad.size:
            i = int(bad[0])
            axis = AXES[int(self.O[i, K.O_AXIS])]
            raise ConfigError(
                f"env.x0.{axis}",
                float(self.F[i, K.F_VALUE]),
                "a start whose error lies inside the controller's barrier (narrow env.x0_spread)",
            )

    def step(self, actions: np.ndarray, index: np.ndarray) -> None:
        """Advance drones ``index`` by one controller period with ``actions[index]``."""
        self.A[index] = actions[index] if actions.shape[0] == self.n else actions
        bundles = (self.fleet, self.task, self.rules, self.A, self.answers)
        self._call("step_kernel", index.size, *bundles, index)

    def _call(self, name: str, n_active: int, *args: Any) -> None:
        """Run a compiled kernel on as many threads as ``n_active`` drones are worth."""
        before = numba.get_num_threads()
        numba.set_num_threads(_threads(n_active))
        try:
            self.kernels[name](*args)
        finally:
            numba.set_num_threads(before)

    # -- what a step produced --------------------------------------------------------
    def state(self, i: int) -> np.ndarray:
        """True paper-form state of drone ``i`` (12,)."""
        x = np.empty(L.NX)
        from ..model.dynamics import plant_to_paper_state

        plant_to_paper_state(self.Y[i, : L.NX], self.P[i], x)
        return x

    def status(self, i: int) -> Status | None:
        """How drone ``i``'s episode ended (None while it runs)."""
        code = int(self.O[i, K.O_STATUS])
        return None if code == K.RUNNING else STATUS_OF_CODE[code]

    def info(self, i: int) -> dict[str, Any]:
        """The ``info`` of drone ``i`` after its last reset or step."""
        ev = self.EV[i]
        met = self.MET[i]
        k = int(self.I[i, K.I_K])
        out: dict[str, Any] = {
            "t": k * self.dt,
            "state": self.state(i),
            "errors": dict(zip(AXES, ev[:6].tolist(), strict=True)),
            "bound_ratio": dict(zip(AXES, ev[6:].tolist(), strict=True)),
            "violated": {a: bool(ev[6 + j] >= 1.0) for j, a in enumerate(AXES)},
            "u_command": self.S[i, K.S_UCMD : K.S_UCMD + 4].copy(),
            "u_applied": self.S[i, K.S_UAPP : K.S_UAPP + 4].copy(),
            "rotor_speeds": self.S[i, K.S_WHELD : K.S_WHELD + 4].copy(),
            "rotor_out_of_range": int(self.I[i, K.I_MASK]),
            "noise_seed": int(self.P[i, L.P_NSEED]),
            **{m.name: _per_axis(m, met) for m in _EPISODE_SO_FAR},
        }
        status = self.status(i)
        if status is not None:
            out["status"] = status.value
            out["message"] = self._message(i, status)
            out["metrics"] = self.episode_metrics(i)
        return out

    def _message(self, i: int, status: Status) -> str:
        ctrl = self.settings.controller
        names = ctrl.state_names() if self.residual and ctrl is not None else ()
        quantity = event_quantity(status, int(self.O[i, K.O_AXIS]), names)
        t = float(self.F[i, K.F_EVENT]) if status is not Status.COMPLETED else self.t_final
        tilt = self.settings.simulation.tilt_limit
        return status_message(status, t, quantity, float(self.F[i, K.F_VALUE]), tilt)

    def episode_metrics(self, i: int) -> dict[str, Any]:
        """Drone ``i``'s episode metrics, as ``BatchResult.metrics`` gives them.

        See :meth:`quadblf.sim.batch.BatchResult.metrics`.

        Computed at every RK4 step by the batches' evaluator
        (:mod:`quadblf.results.online`); ``u1_steady`` here is the final
        row's ``U1`` (no steady window is kept per drone).
        """
        from ..sim.batch import BatchResult

        b = self.bounds.reshape(2, 6).T
        res = BatchResult(
            values=self.MET[i : i + 1].copy(),
            results={},
            runs=None,
            bounds=b[None],
            settings={"simulation": {"tilt_limit": self.settings.simulation.tilt_limit},
                      "tol": self.settings.tol},
        )  # fmt: skip
        return res.metrics(0)
