"""Reference trajectories: position, its first four derivatives, and yaw.

Every reference returns, at time ``t``, the desired position ``(x_d, y_d, z_d)``
(paper frame, **z positive down**) with velocity, acceleration, jerk and snap,
and the desired yaw with its first two derivatives. The paper's trajectory,
eqs. (48)-(49), is :class:`PaperTrajectory`; it jumps at ``t = 3 s``, where its
derivatives are those of the branch in force (``t >= t_jump`` is the second
branch).

References register like controllers (:func:`register`): the registry knows
each reference class by name and by kind, and the CLI's ``--trajectory``
choices, configuration files, sweeps and environments take their names from
it. A reference is a frozen dataclass of its parameters that packs itself into
a flat vector ``R`` (``R[R_KIND]`` names its kind).

* The built-in references are evaluated by :func:`reference_kernel`, one
  compiled dispatch over their kinds, which every compiled time loop calls.
* A reference from outside the package brings its own compiled ``eval(p, t,
  r)`` over its parameter vector ``p``; the simulator binds it into copies of
  its loops (:func:`reference_sampler`), compiled only when such a reference
  is flown (``docs/references.md``).
"""

from __future__ import annotations

import hashlib
import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, fields, is_dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from . import _layout as L
from ._compile.cache import compiled
from ._compile.jit import kernel as _compile_kernel
from ._compile.specialize import instantiate, law_tag
from ._registry import NAME, USER_KIND_BASE, ordered_names, remove, user_kind
from .errors import ConfigError, check_finite, check_name, check_positive

__all__ = [
    "Reference",
    "ReferenceSample",
    "Vec3",
    "Hover",
    "Step",
    "PaperTrajectory",
    "Circle",
    "Helix",
    "Lemniscate",
    "AttitudeTrajectory",
    "Tabulated",
    "REFERENCES",
    "USER_KIND_BASE",
    "X",
    "Y",
    "Z",
    "YAW",
    "ROLL",
    "PITCH",
    "SAMPLE_SIZE",
    "kernel",
    "register",
    "unregister",
    "get",
    "names",
    "by_kind",
    "check_registered",
    "reference_from_dict",
    "reference_kernel",
    "reference_sampler",
    "reference_tag",
    "START_RULES",
    "start_rule",
    "run_start",
]


def kernel(fn: Any) -> Any:
    """Compile a reference's ``eval(p, t, r)`` for quadblf's simulators.

    ``numba.njit`` with the options of quadblf's own kernels (machine code cached
    on disk, apart for each module a file is imported as; NumPy's error model).
    ``eval`` writes the reference sample ``r`` by name (``r[X + k]``: the k-th
    derivative of the desired x, ...; see ``docs/references.md``).

    Parameters
    ----------
    fn : callable
        ``fn(p, t, r) -> None``: ``p`` the reference's parameters, ``t`` the time (s).

    Returns
    -------
    numba dispatcher
        What the reference class's ``eval`` takes.
    """
    return _compile_kernel(fn)


jit = kernel

# where a reference sample r holds what (``r[X + k]``: the k-th derivative of x_d, k <= 4)
X = L.REF_X
"""First slot of x_d in a reference sample ``r``: ``r[X + k]`` is its k-th derivative (k <= 4)."""
Y = L.REF_Y
"""First slot of y_d: ``r[Y + k]``, k <= 4."""
Z = L.REF_Z
"""First slot of z_d (m, positive down): ``r[Z + k]``, k <= 4."""
YAW = L.REF_PSI
"""First slot of psi_d: ``r[YAW + k]``, k <= 2."""
ROLL = L.REF_ATT
"""First slot of an attitude reference's roll: ``r[ROLL + k]``, k <= 2 (zero if not written)."""
PITCH = L.REF_ATT + 3
"""First slot of an attitude reference's pitch: ``r[PITCH + k]``, k <= 2."""
SAMPLE_SIZE = L.NREF
"""Length of a reference sample ``r``."""

# R layout of the built-in references: [kind, x0, y0, z0, psi0, psi_rate, p6, p7, p8, p9, ...];
# of a registered reference from outside the package: [kind, p0, p1, ...] (its parameters)


@jit
def _yaw(R: np.ndarray, t: float, r: np.ndarray) -> None:
    r[L.REF_PSI] = R[4] + R[5] * t
    r[L.REF_PSI + 1] = R[5]
    r[L.REF_PSI + 2] = 0.0


@jit
def _sin_axis(r: np.ndarray, k: int, offset: float, amp: float, w: float, arg: float) -> None:
    """Fill slot group ``k`` with ``offset + amp sin(arg)`` and its derivatives (d arg/dt = w)."""
    s = math.sin(arg)
    c = math.cos(arg)
    r[k] = offset + amp * s
    r[k + 1] = amp * w * c
    r[k + 2] = -amp * w * w * s
    r[k + 3] = -amp * w * w * w * c
    r[k + 4] = amp * w * w * w * w * s


@jit
def _sin3(r: np.ndarray, k: int, amp: float, w: float, arg: float) -> None:
    """``amp sin(arg)`` and its first two derivatives into ``r[k:k+3]``."""
    s = math.sin(arg)
    r[k] = amp * s
    r[k + 1] = amp * w * math.cos(arg)
    r[k + 2] = -amp * w * w * s


@jit
def _const_axis(r: np.ndarray, k: int, value: float) -> None:
    r[k] = value
    for j in range(1, 5):
        r[k + j] = 0.0


@jit
def reference_kernel(R: np.ndarray, t: float, r: np.ndarray) -> None:
    """Evaluate the reference ``R`` at time ``t`` into ``r`` (NREF,).

    ``r = [x, x', x'', x''', x'''', y (5), z (5), psi, psi', psi'']``.
    """
    kind = int(R[L.R_KIND])
    _yaw(R, t, r)
    for j in range(6):
        r[L.REF_ATT + j] = 0.0
    if kind == L.REF_HOVER:
        _const_axis(r, L.REF_X, R[1])
        _const_axis(r, L.REF_Y, R[2])
        _const_axis(r, L.REF_Z, R[3])
    elif kind == L.REF_STEP:
        if t < R[6]:
            _const_axis(r, L.REF_X, R[1])
            _const_axis(r, L.REF_Y, R[2])
            _const_axis(r, L.REF_Z, R[3])
        else:
            _const_axis(r, L.REF_X, R[7])
            _const_axis(r, L.REF_Y, R[8])
            _const_axis(r, L.REF_Z, R[9])
    elif kind == L.REF_PAPER:
        # eqs. (48)-(49): zero before t_jump, then A sin(w t) (+ y offset)
        _const_axis(r, L.REF_Z, R[3])
        if t < R[6]:
            _const_axis(r, L.REF_X, R[1])
            _const_axis(r, L.REF_Y, R[2])
        else:
            w = R[8]
            _sin_axis(r, L.REF_X, 0.0, R[7], w, w * t)
            _sin_axis(r, L.REF_Y, R[9], R[7], w, w * t)
    elif kind == L.REF_CIRCLE or kind == L.REF_HELIX:
        rad = R[6]
        w = R[7]
        arg = w * t + R[8]
        # x = cx + rad cos(arg) = cx + rad sin(arg + pi/2)
        _sin_axis(r, L.REF_X, R[1], rad, w, arg + 0.5 * math.pi)
        _sin_axis(r, L.REF_Y, R[2], rad, w, arg)
        vz = R[9]
        r[L.REF_Z] = R[3] + vz * t
        r[L.REF_Z + 1] = vz
        for j in range(2, 5):
            r[L.REF_Z + j] = 0.0
    elif kind == L.REF_LEMNISCATE:
        # lemniscate of Gerono: x = cx + a sin(s), y = cy + (a/2) sin(2 s), s = w t + phase
        a = R[6]
        w = R[7]
        arg = w * t + R[8]
        _sin_axis(r, L.REF_X, R[1], a, w, arg)
        _sin_axis(r, L.REF_Y, R[2], 0.5 * a, 2.0 * w, 2.0 * arg)
        _const_axis(r, L.REF_Z, R[3])
    elif kind == L.REF_ATTITUDE:
        # hold a position; roll and pitch references A sin(w t + phase)
        _const_axis(r, L.REF_X, R[1])
        _const_axis(r, L.REF_Y, R[2])
        _const_axis(r, L.REF_Z, R[3])
        _sin3(r, L.REF_ATT, R[6], R[7], R[7] * t + R[8])
        _sin3(r, L.REF_ATT + 3, R[9], R[10], R[10] * t + R[11])
    elif kind == L.REF_TABLE:
        _table(R, t, r)
    else:
        for j in range(L.NREF):
            r[j] = math.nan


@jit
def _poly_derivative(R: np.ndarray, base: int, k: int, s: float, m: int) -> float:
    """The ``m``-th derivative at ``s`` of ``sum_j R[base + j] s**j`` (``j < k``)."""
    acc = 0.0
    for j in range(k - 1, m - 1, -1):
        f = 1.0
        for i in range(j - m + 1, j + 1):
            f *= i
        acc = acc * s + f * R[base + j]
    return acc


@jit
def _table(R: np.ndarray, t: float, r: np.ndarray) -> None:
    """A :class:`Tabulated` reference: ``R[NR:]`` holds the ``n + 1`` breaks, then
    the ascending-power coefficients (``k`` per segment, in the segment's own
    ``s = (t - t_i) / (t_{i+1} - t_i)``) of x, y, z and yaw, segment after
    segment. Outside the breaks it holds the end point, with zero derivatives."""
    n = int(R[L.R_TAB_N])
    k = int(R[L.R_TAB_K])
    b = L.NR
    hold = t < R[b] or t >= R[b + n]
    if t < R[b]:
        i = 0
        s = 0.0
    elif t >= R[b + n]:
        i = n - 1
        s = 1.0
    else:  # breaks[i] <= t < breaks[i + 1], by bisection
        lo = 0
        hi = n
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if R[b + mid] <= t:
                lo = mid
            else:
                hi = mid
        i = lo
        s = (t - R[b + i]) / (R[b + i + 1] - R[b + i])
    inv_h = 1.0 / (R[b + i + 1] - R[b + i])
    c0 = b + n + 1
    for ch in range(4):
        base = c0 + (ch * n + i) * k
        slot = L.REF_PSI if ch == 3 else L.REF_X + 5 * ch
        scale = 1.0
        for m in range(3 if ch == 3 else 5):
            if hold and m > 0:
                r[slot + m] = 0.0
            else:
                r[slot + m] = scale * _poly_derivative(R, base, k, s, m)
            scale *= inv_h


@dataclass(frozen=True)
class ReferenceSample:
    """A reference evaluated at times ``t`` (arrays of shape ``(n,)`` or ``(n, 3)``).

    Attributes
    ----------
    t : (n,) s
    position, velocity, acceleration, jerk, snap : (n, 3)
        ``(x, y, z)`` and derivatives, SI units, z positive down.
    yaw, yaw_rate, yaw_acceleration : (n,)
        rad, rad/s, rad/s^2.
    attitude : (n, 6)
        ``[phi, phi', phi'', theta, theta', theta'']`` of an attitude reference
        (zero for position references).
    """

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    snap: np.ndarray
    yaw: np.ndarray
    yaw_rate: np.ndarray
    yaw_acceleration: np.ndarray
    attitude: np.ndarray


@dataclass(frozen=True)
class Reference:
    """Base class of references: a frozen dataclass of parameters, registered by name.

    A reference class declares, as class attributes:

    ``name``
        Stable registry name (CLI ``--trajectory``, config ``[reference] type``,
        sweeps, result files): a lower-case identifier.
    ``kind``
        The integer ``R[R_KIND]`` of its packed vector: declared by the built-in
        references, given by :func:`register` to the others.
    ``eval``
        A reference from outside the package: ``staticmethod`` of its compiled
        ``eval(p, t, r)`` (decorated with :func:`kernel`), which writes the
        sample ``r`` at time ``t`` (s) from its parameter vector ``p``
        (:meth:`parameters`, in that order): ``r[X + k]``, ``r[Y + k]``,
        ``r[Z + k]`` the k-th derivatives of the position (k <= 4, m, z
        positive down), ``r[YAW + k]`` those of the yaw (k <= 2) and,
        optionally, ``r[ROLL + k]``, ``r[PITCH + k]`` (an attitude reference,
        zero otherwise). ``None`` for the built-in references, which
        :func:`reference_kernel` evaluates.
    ``smooth``
        False if the reference or its derivatives jump (:attr:`discontinuities`).

    and its parameters as dataclass fields with defaults (``float``, or
    :data:`Vec3` for a point); each must be finite.
    """

    kind: ClassVar[int] = -1
    name: ClassVar[str] = ""
    smooth: ClassVar[bool] = True
    eval: ClassVar[Any] = None

    @property
    def discontinuities(self) -> tuple[float, ...]:
        """Times at which the reference or its derivatives jump (s)."""
        return ()

    def parameters(self) -> tuple[float, ...]:
        """The parameter vector ``p`` its ``eval`` reads: by default every field in
        declaration order, a point as its three numbers. Override it to pack derived
        values instead."""
        out: list[float] = []
        for f in fields(self):
            v = getattr(self, f.name)
            out.extend(float(c) for c in v) if isinstance(v, tuple) else out.append(float(v))
        return tuple(out)

    def pack(self) -> np.ndarray:
        """The flat parameter vector used by the compiled kernels, shape ``(>= NR,)``:
        ``R[R_KIND]`` then :meth:`parameters`."""
        p = np.asarray(self.parameters(), dtype=float).ravel()
        R = np.zeros(max(L.NR, 1 + p.size))
        R[L.R_KIND] = self.kind
        R[1 : 1 + p.size] = p
        return R

    def evaluate(self, t: float | np.ndarray) -> ReferenceSample:
        """Evaluate at time(s) ``t`` (s).

        Returns
        -------
        ReferenceSample
        """
        tt = np.atleast_1d(np.asarray(t, dtype=float))
        R = self.pack()
        out = np.empty((tt.size, L.NREF))
        sample = reference_sampler(type(self))
        for i, ti in enumerate(tt):
            sample(R, float(ti), out[i])
        pos = out[:, [L.REF_X, L.REF_Y, L.REF_Z]]

        def d(j: int) -> np.ndarray:
            return out[:, [L.REF_X + j, L.REF_Y + j, L.REF_Z + j]]

        return ReferenceSample(
            t=tt,
            position=pos,
            velocity=d(1),
            acceleration=d(2),
            jerk=d(3),
            snap=d(4),
            yaw=out[:, L.REF_PSI],
            yaw_rate=out[:, L.REF_PSI + 1],
            yaw_acceleration=out[:, L.REF_PSI + 2],
            attitude=out[:, L.REF_ATT : L.REF_ATT + 6],
        )

    def start_state(self, t0: float = 0.0) -> np.ndarray:
        """The paper-form state ``(12,)`` on the reference at ``t0``: its position,
        velocity and yaw (with their rates), and its attitude for an attitude
        reference (level otherwise)."""
        s = self.evaluate(t0)
        x = np.zeros(L.NX)
        x[0], x[1] = s.attitude[0, 0], s.attitude[0, 1]
        x[2], x[3] = s.attitude[0, 3], s.attitude[0, 4]
        x[4], x[5] = s.yaw[0], s.yaw_rate[0]
        x[6], x[7] = s.position[0, 2], s.velocity[0, 2]
        x[8], x[9] = s.position[0, 0], s.velocity[0, 0]
        x[10], x[11] = s.position[0, 1], s.velocity[0, 1]
        return x

    def to_dict(self) -> dict[str, Any]:
        """Settings as a plain mapping, with ``type`` naming the reference."""
        d: dict[str, Any] = {"type": self.name}
        for f in fields(self):
            v = getattr(self, f.name)
            d[f.name] = list(v) if isinstance(v, tuple) else v
        return d

    def _check(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            name = f"reference.{f.name}"
            if f.type in ("Vec3", Vec3):  # a point: exactly three numbers, never a scalar
                if not isinstance(v, tuple | list | np.ndarray) or len(v) != 3:
                    raise ConfigError(name, v, "three numbers (x, y, z) in m")
                object.__setattr__(
                    self, f.name, tuple(check_finite(f"{name}[{i}]", c) for i, c in enumerate(v))
                )
            else:  # a scalar: a number, never a list
                object.__setattr__(self, f.name, check_finite(name, v))

    def __post_init__(self) -> None:
        self._check()


Vec3 = tuple[float, float, float]
"""A point's type annotation in a reference's fields: three numbers ``(x, y, z)`` in m."""


@dataclass(frozen=True)
class _Header(Reference, ABC):
    """The built-in references' layout: ``R = [kind, base point (3), yaw, yaw rate,
    parameters...]``, read by :func:`reference_kernel`.

    Common parameters: ``yaw`` (rad) and ``yaw_rate`` (rad/s); ``psi_d = yaw + yaw_rate t``.
    """

    @abstractmethod
    def _base(self) -> tuple[float, float, float]:
        """Base position (start, centre or hover point) in m."""

    def _params(self) -> tuple[float, ...]:
        return ()

    def pack(self) -> np.ndarray:
        """The flat parameter vector used by the compiled kernel, shape ``(NR,)``."""
        R = np.zeros(L.NR)
        R[L.R_KIND] = self.kind
        R[1:4] = self._base()
        R[4] = getattr(self, "yaw", 0.0)
        R[5] = getattr(self, "yaw_rate", 0.0)
        extra = self._params()
        R[6 : 6 + len(extra)] = extra
        return R


# ---------------------------------------------------------------------------
# the registry
# ---------------------------------------------------------------------------

_NAME = NAME
_BY_NAME: dict[str, type[Reference]] = {}
_BY_KIND: dict[int, type[Reference]] = {}
REFERENCES: Mapping[str, type[Reference]] = MappingProxyType(_BY_NAME)
"""Reference classes by their CLI/config name, in registration order (read-only, live)."""

_PROBE_TIMES = (0.0, 0.7310, 2.5)
_PAST_END = 8  # slots past the sample the probe watches for stray writes
_SENTINEL = 7.25e301


def _is_builtin(cls: type) -> bool:
    return cls.__module__ == __name__


def register(cls: type[Reference]) -> type[Reference]:
    """Class decorator: add a reference class to the registry.

    A class from outside the package gets its kind (:func:`user_kind`) and is
    checked: a frozen dataclass subclass of :class:`Reference` with a valid,
    unused ``name``, every field with a default, and a compiled ``eval``
    that, probed on the default instance's packed vector at a few times,
    writes a finite value into each position and yaw slot of the sample and
    nothing past its end.

    Raises
    ------
    ConfigError
        One line naming the class and what is wrong. Registering the same
        class again (a module reloaded) replaces it.
    """
    if not (isinstance(cls, type) and issubclass(cls, Reference)):
        raise ConfigError("reference class", cls, "a subclass of quadblf.references.Reference")
    where = cls.__qualname__
    # its own decorator, not only the base's fields: else its fields are not parameters
    own = "__dataclass_params__" in cls.__dict__ and is_dataclass(cls)
    if not own or not cls.__dataclass_params__.frozen:  # type: ignore[attr-defined]
        raise ConfigError(where, cls.__name__, "a class decorated with @dataclass(frozen=True)")
    name = cls.__dict__.get("name", "")
    if not isinstance(name, str) or not _NAME.match(name):
        raise ConfigError(f"{where}.name", name, "a lower-case identifier of at most 32 characters")
    if _is_builtin(cls):
        kind = cls.__dict__.get("kind", -1)
        if not isinstance(kind, int) or not 0 <= kind < L.REF_KINDS:
            raise ConfigError(f"{where}.kind", kind, f"a built-in kind in [0, {L.REF_KINDS})")
    else:
        kind = user_kind(name)
    for other, what, value in (
        (_BY_NAME.get(name), "name", name),
        (_BY_KIND.get(kind), "kind", kind),
    ):
        same = other is not None and (other.__module__, other.__qualname__) == (
            cls.__module__,
            cls.__qualname__,
        )
        if other is not None and not same:
            raise ConfigError(
                f"{where}.{what}",
                value,
                f"a {what} no other reference has ({other.__module__}.{other.__qualname__} has it)",
            )
    if not _is_builtin(cls):
        cls.kind = kind
        _check_user_reference(cls)
    _BY_NAME[name] = cls
    _BY_KIND[kind] = cls
    return cls


def _one_line(exc: BaseException) -> str:
    """An exception as one short line (numba's typing errors run over many)."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    text = lines[0] if lines else ""
    return f"{type(exc).__name__}: {text}"[:200]


def _check_user_reference(cls: type[Reference]) -> None:
    """Probe a reference class from outside the package (see :func:`register`)."""
    where = cls.__qualname__
    ev = cls.eval
    if ev is None or not callable(ev):
        raise ConfigError(
            f"{where}.eval", ev, "staticmethod(f) of a compiled f(p, t, r) writing the sample r"
        )
    if not hasattr(ev, "py_func") and not _jit_disabled():
        raise ConfigError(
            f"{where}.eval",
            getattr(ev, "__name__", ev),
            "a compiled function: decorate it with quadblf.references.kernel",
        )
    try:
        ref = cls()
    except ConfigError:
        raise
    except Exception as exc:
        raise ConfigError(
            f"{where}()", where, f"a class whose fields all have defaults ({_one_line(exc)})"
        ) from None
    try:
        R = ref.pack()
    except Exception as exc:
        raise ConfigError(
            f"{where}.parameters()", where, f"a tuple of numbers ({_one_line(exc)})"
        ) from None
    if R.ndim != 1 or not np.all(np.isfinite(R)):
        raise ConfigError(f"{where}.parameters()", R[1:].tolist()[:8], "finite numbers")
    slots = [*range(L.REF_X, L.REF_PSI + 3)]
    for t in _PROBE_TIMES:
        buf = np.full(L.NREF + _PAST_END, _SENTINEL)
        r = buf[: L.NREF]
        r[:] = np.nan
        r[L.REF_ATT : L.REF_ATT + 6] = 0.0
        try:
            ev(R[1:], t, r)
        except IndexError as exc:  # run as Python (NUMBA_DISABLE_JIT=1): bounds are checked
            raise ConfigError(
                f"{where}.eval",
                f"an index past the end of p or r at t = {t:g} s",
                f"reads p[:{R.size - 1}] and writes the {L.NREF} slots of r only "
                f"({_one_line(exc)})",
            ) from None
        except Exception as exc:
            raise ConfigError(
                f"{where}.eval", f"eval(p, t={t:g}, r)", f"a function that runs ({_one_line(exc)})"
            ) from None
        if np.any(buf[L.NREF :] != _SENTINEL):
            raise ConfigError(
                f"{where}.eval",
                f"a write past r[{L.NREF - 1}]",
                f"writes into the {L.NREF} slots of the sample r only",
            )
        bad = [j for j in slots if not math.isfinite(r[j])]
        bad += [j for j in range(L.REF_ATT, L.NREF) if not math.isfinite(r[j])]
        if bad:
            raise ConfigError(
                f"{where}.eval",
                f"r[{', '.join(_SLOT_NAMES[j] for j in bad[:4])}"
                + (", ..." if len(bad) > 4 else "")
                + f"] at t = {t:g} s not finite or not written",
                "a finite value in each of r[X + k], r[Y + k], r[Z + k] (k <= 4) and "
                "r[YAW + k] (k <= 2)",
            )


_SLOT_NAMES = {
    **{
        L.REF_X + 5 * i + k: f"{a} + {k}" if k else a for i, a in enumerate("XYZ") for k in range(5)
    },
    **{L.REF_PSI + k: f"YAW + {k}" if k else "YAW" for k in range(3)},
    **{
        L.REF_ATT + 3 * i + k: f"{a} + {k}" if k else a
        for i, a in enumerate(("ROLL", "PITCH"))
        for k in range(3)
    },
}


def _jit_disabled() -> bool:
    import numba

    return bool(getattr(numba.config, "DISABLE_JIT", False))


START_RULES = ("auto", "origin", "reference")
"""Where a run may start: ``x0="auto"`` (the default), ``"origin"`` or ``"reference"``."""


def start_rule(
    reference: Reference, start: Any = "auto", *, states_given: bool = False, field: str = "x0"
) -> str:
    """Where a run on ``reference`` starts: ``"origin"`` or ``"reference"``.

    The one rule :func:`quadblf.simulate`, :class:`quadblf.sim.batch.Run` and the CLI
    (``--start``, ``[initial_state] start``) follow. ``"auto"`` is the origin for the
    paper's trajectory (its section 7 starts there) or when single initial states are
    given (``states_given``: the CLI's ``[initial_state] z = ...`` then sets them from
    the origin), and the reference at t = 0 otherwise (:meth:`Reference.start_state`),
    so that a circle or a hover elsewhere starts without a jump.

    Parameters
    ----------
    reference : Reference
    start : {"auto", "origin", "reference"}
    states_given : bool
        Whether single states of the start are given, to be set from its base.
    field : str
        Field name in the error message.

    Raises
    ------
    ConfigError
        For any other ``start``.
    """
    if not isinstance(start, str) or start not in START_RULES:
        raise ConfigError(field, start, "one of " + ", ".join(START_RULES) + " or 12 states")
    if start != "auto":
        return start
    return "origin" if states_given or reference.name == PaperTrajectory.name else "reference"


def run_start(
    reference: Reference, start: Any = "auto", *, states_given: bool = False, field: str = "x0"
) -> tuple[str, np.ndarray]:
    """The rule :func:`start_rule` chooses and the paper-form state ``(12,)`` it gives."""
    rule = start_rule(reference, start, states_given=states_given, field=field)
    return rule, np.zeros(L.NX) if rule == "origin" else reference.start_state()


def unregister(name: str) -> None:
    """Remove a reference from the registry (e.g. one defined by a test)."""
    remove(_BY_NAME, _BY_KIND, name)


def names() -> tuple[str, ...]:
    """Registered names: the built-in references by kind, then the others by name."""
    return ordered_names(_BY_NAME)


def get(name: Any, *, field: str = "reference.type") -> type[Reference]:
    """The reference class registered as ``name``.

    Raises
    ------
    ConfigError
        Naming ``field`` and the registered names, for anything else.
    """
    return _BY_NAME[check_name(field, name, REFERENCES)]


def by_kind(kind: Any, *, field: str = "R[kind]") -> type[Reference]:
    """The reference class of a packed kind ``R[R_KIND]``.

    Raises
    ------
    ConfigError
        Naming ``field`` and the registered kinds, for anything else.
    """
    try:
        k = int(kind)
        if k == kind:
            return _BY_KIND[k]
    except (KeyError, ValueError, TypeError, OverflowError):
        pass
    known = ", ".join(f"{c.kind} ({c.name})" for c in map(get, names()))
    raise ConfigError(field, kind, "a registered reference kind: " + known)


def kinds() -> np.ndarray:
    """The registered kinds (float64, as ``R[:, R_KIND]`` holds them)."""
    return np.array(sorted(_BY_KIND), dtype=float)


def check_registered(reference: Any, *, field: str = "reference") -> type[Reference]:
    """The registered class ``reference`` (an instance) is flown as: its own, or the
    registered class it derives from.

    Raises
    ------
    ConfigError
        For anything else.
    """
    if not isinstance(reference, Reference):
        raise ConfigError(field, reference, "a Reference (e.g. PaperTrajectory())")
    cls = _BY_KIND.get(type(reference).kind)
    # a subclass flies as its registered class: with that class's eval, not one of its own
    if cls is None or not isinstance(reference, cls) or type(reference).eval is not cls.eval:
        raise ConfigError(
            field,
            type(reference).__qualname__,
            "an instance of a registered reference class (decorate the class with "
            "quadblf.references.register); registered: " + ", ".join(names()),
        )
    return cls


# ---------------------------------------------------------------------------
# binding a reference's eval into the compiled loops
# ---------------------------------------------------------------------------


@jit
def _unbound_eval(p: np.ndarray, t: float, r: np.ndarray) -> None:
    for j in range(L.NREF):
        r[j] = math.nan


user_reference_eval = _unbound_eval
user_reference_kind = -1.0


@jit
def bound_reference_kernel(R: np.ndarray, t: float, r: np.ndarray) -> None:
    """:func:`reference_kernel` with one reference from outside the package added.

    A template: :func:`reference_sampler` makes copies in which
    ``user_reference_eval`` and ``user_reference_kind`` are a registered
    class's ``eval`` and kind; the time loops bound to it call the copy
    instead of :func:`reference_kernel`. Its attitude slots are zero unless
    its ``eval`` writes them; every other kind is :func:`reference_kernel`'s.
    """
    if R[L.R_KIND] == user_reference_kind:
        for j in range(6):
            r[L.REF_ATT + j] = 0.0
        user_reference_eval(R[1:], t, r)
    else:
        reference_kernel(R, t, r)


def _class_of(reference: Reference | type[Reference]) -> type[Reference]:
    return reference if isinstance(reference, type) else type(reference)


def reference_tag(reference: Reference | type[Reference]) -> str:
    """The part of a compiled copy's tag that names the reference it is bound to:
    ``""`` for the built-in ones (the loops' own dispatch), else the name and a
    digest of the files its ``eval`` comes from (:func:`quadblf._compile.specialize.law_tag`)."""
    cls = _class_of(reference)
    if cls.eval is None:
        return ""
    return law_tag(cls.name, (cls.eval,))


def reference_sampler(reference: Reference | type[Reference]) -> Any:
    """The compiled ``(R, t, r)`` that evaluates a reference (class or instance).

    :func:`reference_kernel` for the built-in references; for one from
    outside the package, a copy of :func:`bound_reference_kernel` bound to its
    ``eval``, made on first use and kept for the process. The simulator binds
    the same function into its loops in place of :func:`reference_kernel`.
    """
    cls = _class_of(reference)
    if cls.eval is None:
        return reference_kernel
    tag = reference_tag(cls)
    copies = compiled(
        (__name__, tag, cls.eval, float(cls.kind)),
        lambda: instantiate(
            globals(),
            ("bound_reference_kernel",),
            {"user_reference_eval": cls.eval, "user_reference_kind": float(cls.kind)},
            tag,
        ),
    )
    return copies["bound_reference_kernel"]


# ---------------------------------------------------------------------------
# the built-in references
# ---------------------------------------------------------------------------


@register
@dataclass(frozen=True)
class Hover(_Header):
    """Hold a position and yaw.

    Parameters
    ----------
    position : (3,) m
        ``(x, y, z)``, z positive down. Default ``(0, 0, 1)``.
    yaw, yaw_rate : rad, rad/s
    """

    kind: ClassVar[int] = L.REF_HOVER
    name: ClassVar[str] = "hover"
    position: Vec3 = (0.0, 0.0, 1.0)
    yaw: float = 0.0
    yaw_rate: float = 0.0

    def _base(self) -> tuple[float, float, float]:
        return self.position


@register
@dataclass(frozen=True)
class Step(_Header):
    """Step from ``start`` to ``end`` at ``t_step`` (a discontinuous reference).

    Parameters
    ----------
    start, end : (3,) m
    t_step : s
    yaw, yaw_rate : rad, rad/s
    """

    kind: ClassVar[int] = L.REF_STEP
    name: ClassVar[str] = "step"
    smooth: ClassVar[bool] = False
    start: Vec3 = (0.0, 0.0, 0.0)
    end: Vec3 = (1.0, 1.0, 1.0)
    t_step: float = 1.0
    yaw: float = 0.0
    yaw_rate: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        check_positive("reference.t_step", self.t_step, "s", allow_zero=True)

    def _base(self) -> tuple[float, float, float]:
        return self.start

    def _params(self) -> tuple[float, ...]:
        return (self.t_step, *self.end)

    @property
    def discontinuities(self) -> tuple[float, ...]:
        return (self.t_step,)


@register
@dataclass(frozen=True)
class PaperTrajectory(_Header):
    """The paper's reference, eqs. (48)-(49).

    ``x_d = 0, y_d = 0`` for ``t < t_jump``; then ``x_d = A sin(w t)``,
    ``y_d = A sin(w t) + y_offset``; ``z_d`` constant, ``psi_d = yaw``.
    Defaults: ``A = 0.5 m``, ``w = 0.1 rad/s``, ``y_offset = 0.5 m``,
    ``t_jump = 3 s``, ``z_d = 1 m`` (z down), yaw 0. At ``t_jump`` the position
    jumps (x: 0 -> 0.148 m, y: 0 -> 0.648 m) and so does the velocity.
    """

    kind: ClassVar[int] = L.REF_PAPER
    name: ClassVar[str] = "paper"
    smooth: ClassVar[bool] = False
    z: float = 1.0
    t_jump: float = 3.0
    amplitude: float = 0.5
    omega: float = 0.1
    y_offset: float = 0.5
    yaw: float = 0.0
    yaw_rate: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        check_positive("reference.t_jump", self.t_jump, "s", allow_zero=True)

    def _base(self) -> tuple[float, float, float]:
        return (0.0, 0.0, self.z)

    def _params(self) -> tuple[float, ...]:
        return (self.t_jump, self.amplitude, self.omega, self.y_offset)

    @property
    def discontinuities(self) -> tuple[float, ...]:
        return (self.t_jump,)


@dataclass(frozen=True)
class _Orbit(_Header):
    """The skeleton Circle, Helix and Lemniscate share: a path about ``center``
    (``(cx, cy, z)``, m) of size ``<size>`` (m, > 0), at ``omega`` (rad/s) from
    ``phase`` (rad), with the common yaw. Packed as ``[center, yaw, yaw_rate,
    size, omega, phase, z_rate]`` (``z_rate`` 0 unless the class has one)."""

    size: ClassVar[str] = "radius"
    """The field giving the path's size."""

    if TYPE_CHECKING:
        center: Vec3
        omega: float
        phase: float

    def __post_init__(self) -> None:
        super().__post_init__()
        check_positive(f"reference.{self.size}", getattr(self, self.size), "m")

    def _base(self) -> tuple[float, float, float]:
        return self.center

    def _params(self) -> tuple[float, ...]:
        return (getattr(self, self.size), self.omega, self.phase, getattr(self, "z_rate", 0.0))


@register
@dataclass(frozen=True)
class Circle(_Orbit):
    """Horizontal circle ``x = cx + R cos(w t + phase)``, ``y = cy + R sin(w t + phase)``.

    Parameters
    ----------
    center : (3,) m
        ``(cx, cy, z)``.
    radius : m
    omega : rad/s
    phase : rad
    yaw, yaw_rate : rad, rad/s
    """

    kind: ClassVar[int] = L.REF_CIRCLE
    name: ClassVar[str] = "circle"
    center: Vec3 = (0.0, 0.0, 1.0)
    radius: float = 0.5
    omega: float = 0.5
    phase: float = 0.0
    yaw: float = 0.0
    yaw_rate: float = 0.0


@register
@dataclass(frozen=True)
class Helix(_Orbit):
    """Circle whose ``z`` changes at a constant ``z_rate`` (m/s along +z, i.e. down).

    A climbing helix has ``z_rate < 0``.
    """

    kind: ClassVar[int] = L.REF_HELIX
    name: ClassVar[str] = "helix"
    center: Vec3 = (0.0, 0.0, 1.0)
    radius: float = 0.5
    omega: float = 0.5
    phase: float = 0.0
    z_rate: float = -0.05
    yaw: float = 0.0
    yaw_rate: float = 0.0


@register
@dataclass(frozen=True)
class Lemniscate(_Orbit):
    """Figure-eight (lemniscate of Gerono): ``x = cx + a sin(s)``, ``y = cy + (a/2) sin(2 s)``.

    ``s = omega t + phase``; ``z`` constant.
    """

    kind: ClassVar[int] = L.REF_LEMNISCATE
    name: ClassVar[str] = "lemniscate"
    size: ClassVar[str] = "a"
    center: Vec3 = (0.0, 0.0, 1.0)
    a: float = 0.5
    omega: float = 0.5
    phase: float = 0.0
    yaw: float = 0.0
    yaw_rate: float = 0.0


@register
@dataclass(frozen=True)
class AttitudeTrajectory(_Header):
    """Hold a position and track sinusoidal roll and pitch references.

    For attitude-subsystem experiments: use with
    ``OuterLoopSettings(attitude_source="reference")`` so that the attitude
    laws receive ``phi_r = roll_amplitude sin(roll_omega t + roll_phase)``
    (pitch likewise) with exact derivatives instead of the position loop's
    commands. The x and y loops are then open; z and yaw are still tracked.
    """

    kind: ClassVar[int] = L.REF_ATTITUDE
    name: ClassVar[str] = "attitude"
    position: Vec3 = (0.0, 0.0, 1.0)
    roll_amplitude: float = 0.2
    roll_omega: float = 2.0
    roll_phase: float = 0.0
    pitch_amplitude: float = 0.1
    pitch_omega: float = 3.0
    pitch_phase: float = 0.0
    yaw: float = 0.0
    yaw_rate: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("roll_amplitude", "pitch_amplitude"):
            v = getattr(self, name)
            if abs(v) >= math.pi / 2:
                raise ConfigError(f"reference.{name}", v, "|amplitude| < pi/2 (rad)")

    def _base(self) -> tuple[float, float, float]:
        return self.position

    def _params(self) -> tuple[float, ...]:
        return (
            self.roll_amplitude,
            self.roll_omega,
            self.roll_phase,
            self.pitch_amplitude,
            self.pitch_omega,
            self.pitch_phase,
        )


_TABLE_COLUMNS = {
    # column -> (channel, derivative order); channels x, y, z, yaw
    **{a: (i, 0) for i, a in enumerate("xyz")},
    **{f"{p}{a}": (i, m) for m, p in enumerate("vajs", 1) for i, a in enumerate("xyz")},
    "yaw": (3, 0),
    "yaw_rate": (3, 1),
    "yaw_acceleration": (3, 2),
}
_SPLINE_DEGREE = 5  # samples without derivatives: a C4 quintic spline (snap continuous)


@register
@dataclass(frozen=True, eq=False)
class Tabulated(_Header):
    """A reference given by samples: a piecewise polynomial through them.

    ``file`` names a CSV file with a header row: ``t`` (s, increasing) and ``x, y,
    z`` (m, z positive down) are required; ``yaw`` (rad) is optional (default
    0). Samples with derivatives (``vx, vy, vz``, then ``ax .. az``, ``jx .. jz``,
    ``sx .. sz``; ``yaw_rate``, ``yaw_acceleration``) are joined by Hermite
    polynomials matching every given derivative at both ends of each interval
    (degree 9 with all four); positions alone by a quintic interpolating spline.
    Before the first sample and after the last the reference holds that point
    with zero derivatives. A relative ``file`` is read from the current folder
    (as a preset file is). In Python, :meth:`from_samples` builds one from arrays.
    """

    kind: ClassVar[int] = L.REF_TABLE
    name: ClassVar[str] = "table"
    file: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.file, str):
            raise ConfigError("reference.file", self.file, "the path of a CSV file (a string)")
        if getattr(self, "_breaks", None) is not None:  # built by from_samples
            return
        if not self.file:
            raise ConfigError(
                "reference.file", self.file, "a CSV file with columns t, x, y, z [, yaw, ...]"
            )
        t, channels = _read_table_file(self.file)
        self._set(*_fit_table(t, channels, "reference.file"))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Tabulated):
            return NotImplemented
        return self.file == other.file and np.array_equal(self._R, other._R)  # type: ignore[attr-defined]

    def __hash__(self) -> int:
        return hash((self.file, self._digest))  # type: ignore[attr-defined]

    def _set(self, breaks: np.ndarray, coef: np.ndarray) -> None:
        """Keep the table, and pack it once (batches hash and pack every run's reference)."""
        object.__setattr__(self, "_breaks", breaks)
        object.__setattr__(self, "_coef", coef)
        n, k = coef.shape[1], coef.shape[2]
        R = np.zeros(L.NR + n + 1 + coef.size)
        R[L.R_KIND] = self.kind
        R[1:4] = coef[:3, 0, 0]
        R[4] = coef[3, 0, 0]
        R[L.R_TAB_N] = n
        R[L.R_TAB_K] = k
        R[L.NR : L.NR + n + 1] = breaks
        R[L.NR + n + 1 :] = coef.ravel()
        object.__setattr__(self, "_R", R)
        object.__setattr__(self, "_digest", hashlib.sha256(R.tobytes()).hexdigest())

    @classmethod
    def from_samples(
        cls,
        t: Any,
        position: Any,
        *,
        velocity: Any = None,
        acceleration: Any = None,
        jerk: Any = None,
        snap: Any = None,
        yaw: Any = None,
        yaw_rate: Any = None,
        yaw_acceleration: Any = None,
    ) -> Tabulated:
        """The reference through samples given as arrays (see the class for how).

        Parameters
        ----------
        t : (n,) s
            Strictly increasing sample times.
        position : (n, 3) m
            ``(x, y, z)``, z positive down.
        velocity, acceleration, jerk, snap : (n, 3), optional
            Derivatives at the samples; each needs the ones before it.
        yaw, yaw_rate, yaw_acceleration : (n,), optional
            rad, rad/s, rad/s^2 (default: yaw 0).

        Raises
        ------
        ConfigError
            Naming the first array that is not finite, of the wrong shape, or
            given without the derivatives below it.
        """
        tt = _float_array("t", t)
        n = tt.shape[0] if tt.ndim == 1 else 0
        channels: dict[tuple[int, int], np.ndarray] = {}
        for m, (key, value) in enumerate(
            zip(("position", "velocity", "acceleration", "jerk", "snap"),
                (position, velocity, acceleration, jerk, snap), strict=True)
        ):  # fmt: skip
            if value is None:
                continue
            a = _float_array(key, value)
            if a.shape != (n, 3):
                raise ConfigError(key, a.shape, f"shape ({n}, 3), one row per time in t")
            for i in range(3):
                channels[(i, m)] = a[:, i]
        for m, (key, value) in enumerate(
            zip(("yaw", "yaw_rate", "yaw_acceleration"), (yaw, yaw_rate, yaw_acceleration),
                strict=True)
        ):  # fmt: skip
            if value is not None:
                a = _float_array(key, value)
                if a.shape != (n,):
                    raise ConfigError(key, a.shape, f"shape ({n},), one value per time in t")
                channels[(3, m)] = a
        if (0, 0) not in channels:
            raise ConfigError("position", None, "the (n, 3) positions at the times t")
        self = cls.__new__(cls)
        object.__setattr__(self, "file", "")
        self._set(*_fit_table(tt, channels, "t"))
        return self

    @property
    def breaks(self) -> np.ndarray:
        """The sample times: the polynomial pieces' ends (s)."""
        return self._breaks.copy()  # type: ignore[attr-defined]

    @property
    def t_end(self) -> float:
        """The last sample's time (s), after which the reference holds its end point."""
        return float(self._breaks[-1])  # type: ignore[attr-defined]

    @property
    def discontinuities(self) -> tuple[float, ...]:
        end = self.evaluate(np.nextafter(self.t_end, -np.inf))
        moving = [end.velocity, end.acceleration, end.jerk, end.snap, end.yaw_rate]
        return (self.t_end,) if any(np.any(v != 0.0) for v in moving) else ()

    def _base(self) -> tuple[float, float, float]:
        c = self._coef  # type: ignore[attr-defined]
        return (float(c[0, 0, 0]), float(c[1, 0, 0]), float(c[2, 0, 0]))

    def pack(self) -> np.ndarray:
        """The parameter vector: the NR header slots, then breaks and coefficients
        (see :func:`_table`), shape ``(NR + n + 1 + 4 n k,)``."""
        return self._R.copy()  # type: ignore[attr-defined]

    def to_dict(self) -> dict[str, Any]:
        """``type`` and ``file``, with the SHA-256 of the packed table (what was flown)."""
        return {"type": self.name, "file": self.file, "sha256": self._digest}  # type: ignore[attr-defined]


def _float_array(name: str, value: Any) -> np.ndarray:
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(name, type(value).__name__, "an array of numbers") from None


MAX_TABLE_BYTES = 256 * 2**20
"""Largest CSV file a :class:`Tabulated` reference reads (10^6 rows of 20 columns is 200 MB)."""


def _read_table_file(path: str) -> tuple[np.ndarray, dict[tuple[int, int], np.ndarray]]:
    """A :class:`Tabulated` reference's CSV file: times and columns by (channel, order)."""
    import csv
    import io

    from .files import read_input_file

    # a FIFO or a device (/dev/zero) is refused before it is read
    raw = read_input_file(path, field="reference.file", what="CSV file", max_bytes=MAX_TABLE_BYTES)
    try:
        rows = list(csv.reader(io.StringIO(raw.decode("utf-8"), newline="")))
    except (UnicodeDecodeError, csv.Error) as exc:
        detail = type(exc).__name__
        raise ConfigError("reference.file", path, f"a readable CSV file ({detail})") from None
    if not rows:
        raise ConfigError("reference.file", path, "a CSV file with a header row t, x, y, z")
    header = [h.strip() for h in rows[0]]
    for h in header:
        if h != "t" and h not in _TABLE_COLUMNS:
            allowed = "t, " + ", ".join(_TABLE_COLUMNS)
            raise ConfigError(f"reference.file column {h!r}", path, f"columns among {allowed}")
    if len(set(header)) != len(header):
        raise ConfigError("reference.file", path, "each column once")
    for need in ("t", "x", "y", "z"):
        if need not in header:
            raise ConfigError(f"reference.file column {need!r}", path, "a column t, x, y and z")
    data = np.empty((len(rows) - 1, len(header)))
    for r, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise ConfigError(f"reference.file line {r}", path, f"{len(header)} values")
        for j, v in enumerate(row):
            try:
                data[r - 2, j] = float(v)
            except ValueError:
                raise ConfigError(f"reference.file line {r}, {header[j]}", v, "a number") from None
    cols = dict(zip(header, data.T, strict=True))
    t = cols.pop("t")
    return t, {_TABLE_COLUMNS[h]: v for h, v in cols.items()}


def _fit_table(
    t: np.ndarray, channels: dict[tuple[int, int], np.ndarray], where: str
) -> tuple[np.ndarray, np.ndarray]:
    """Breaks ``(n + 1,)`` and ascending coefficients ``(4, n, k)`` through the samples.

    ``channels[(c, m)]``: the ``m``-th derivative of channel ``c`` (x, y, z,
    yaw) at ``t``. Each channel's orders must be 0, 1, .. without gaps; a
    channel with derivatives is joined by Hermite polynomials
    (:func:`hermite_pieces`), one without by a quintic interpolating spline
    (:func:`scipy.interpolate.make_interp_spline`), written as its Hermite
    pieces through its value, slope and curvature at the samples.
    """
    from scipy.interpolate import make_interp_spline

    if t.ndim != 1 or t.size < 2:
        raise ConfigError(where, t.shape, "at least two sample times")
    if not np.all(np.isfinite(t)) or not np.all(np.diff(t) > 0.0):
        raise ConfigError(where, "t", "finite, strictly increasing sample times (s)")
    for (c, m), v in channels.items():
        if not np.all(np.isfinite(v)):
            i = int(np.argmin(np.isfinite(v)))
            name = (*"xyz", "yaw")[c] + (f" derivative {m}" if m else "")
            raise ConfigError(f"{where}: {name} at t = {t[i]:g} s", float(v[i]), "a finite number")
    ders: list[np.ndarray | None] = []  # per channel: (n + 1, q + 1) derivatives at t
    for c in range(4):
        orders = sorted(m for (cc, m) in channels if cc == c)
        if not orders:  # yaw not given: zero
            ders.append(None)
            continue
        if orders != list(range(len(orders))):
            name = (*"xyz", "yaw")[c]
            raise ConfigError(
                where, f"{name} derivatives {orders}", "every derivative below the highest given"
            )
        if len(orders) == 1:
            if t.size <= _SPLINE_DEGREE:
                raise ConfigError(
                    where, t.size, f"at least {_SPLINE_DEGREE + 1} samples (or their derivatives)"
                )
            # the quintic spline's value, slope and curvature at the samples determine
            # each of its pieces: the Hermite pieces below are that spline
            spl = make_interp_spline(t, channels[(c, 0)], k=_SPLINE_DEGREE)
            ders.append(np.stack([channels[(c, 0)], spl(t, nu=1), spl(t, nu=2)], axis=1))
        else:
            ders.append(np.stack([channels[(c, m)] for m in orders], axis=1))
    k = max(2 * d.shape[1] for d in ders if d is not None)
    coef = np.zeros((4, t.size - 1, k))
    for c, d in enumerate(ders):
        if d is not None:
            coef[c, :, : 2 * d.shape[1]] = hermite_pieces(t, d)
    return t.copy(), coef


def hermite_pieces(t: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Coefficients of the Hermite pieces through derivatives ``d`` at times ``t``.

    Parameters
    ----------
    t : (n + 1,)
        Strictly increasing times.
    d : (n + 1, q + 1)
        ``d[i, m]``: the ``m``-th derivative at ``t[i]``.

    Returns
    -------
    (n, 2 q + 2)
        Piece ``i`` is ``sum_j a[i, j] s**j`` in ``s = (t - t_i) / h_i``
        (``h_i = t_{i+1} - t_i``), the polynomial of degree ``2 q + 1`` with
        the given derivatives at both ends.

    Notes
    -----
    Each piece is solved in its own scaled variable and relative to its start
    value (the end's value enters only as the difference ``d[i+1, 0] -
    d[i, 0]``), so the high coefficients come from the small differences of
    the data and not from cancellation between large numbers: a degree-9
    piece of 20 ms through positions of order 1 m then gives its fourth
    derivative to about 1e-5 m/s^4 instead of 1e-3 (power or Bernstein
    coefficients of the unshifted positions).
    """
    q = d.shape[1] - 1
    h = np.diff(t)[:, None]
    scale = h ** np.arange(q + 1)  # d^m/ds^m = h^m d^m/dt^m
    d0, d1 = d[:-1] * scale, d[1:] * scale
    fact = np.array([math.factorial(m) for m in range(q + 1)], dtype=float)
    lo = d0 / fact  # a_m = (d^m f/ds^m)(0) / m!, m <= q
    lo[:, 0] = 0.0  # relative to the start value
    end = d1.copy()
    end[:, 0] -= d[:-1, 0]
    # at s = 1: sum_j a_j j!/(j-m)! = end_m; the unknowns are a_{q+1} .. a_{2q+1}
    j_hi = np.arange(q + 1, 2 * q + 2)
    j_lo = np.arange(q + 1)

    def falling(j: np.ndarray) -> np.ndarray:
        return np.array([[math.perm(int(jj), m) for jj in j] for m in range(q + 1)], dtype=float)

    rhs = end - lo @ falling(j_lo).T
    a_hi = np.linalg.solve(falling(j_hi), rhs.T).T
    out = np.concatenate([lo, a_hi], axis=1)
    out[:, 0] = d[:-1, 0]
    return out


def reference_from_dict(data: dict[str, Any], *, default: str = "paper") -> Reference:
    """Build a reference from a mapping such as a TOML table.

    ``type`` names the reference (one of :data:`REFERENCES`, registered references
    from plugins included); other keys are
    its fields. Unknown keys raise :class:`ConfigError`. A ``table`` may carry
    the ``sha256`` its :meth:`Tabulated.to_dict` recorded: a file that has
    changed since is refused.
    """
    data = dict(data)
    name = check_name("reference.type", data.pop("type", default), REFERENCES)
    cls = REFERENCES[name]
    digest = data.pop("sha256", None) if cls is Tabulated else None
    known = {f.name for f in fields(cls)}
    for key, value in data.items():
        if key not in known:
            raise ConfigError(
                f"reference.{key}",
                value,
                f"a field of the {name!r} reference: " + ", ".join(sorted(known)),
            )
    ref = cls(**data)
    if digest is not None and ref.to_dict()["sha256"] != digest:
        raise ConfigError(
            "reference.sha256",
            digest,
            f"the digest of the table in {ref.to_dict()['file']!r} "
            "(the file has changed since the run that recorded it)",
        )
    return ref


def markdown_table() -> str:
    """README's table of the references: name, keys with their defaults, description.

    A test checks that README.md carries exactly this table.
    """
    rows = ["| `type` | keys (defaults) | what it is |", "| --- | --- | --- |"]
    for name, cls in REFERENCES.items():
        if cls.kind >= USER_KIND_BASE:
            continue
        keys = ", ".join(
            f"`{f.name}` (required)"
            if f.default == ""
            else f"`{f.name}` = {list(f.default) if isinstance(f.default, tuple) else f.default}"
            for f in fields(cls)
        )
        doc = (cls.__doc__ or "").strip().split("\n\n")[0].replace("\n", " ")
        rows.append(f"| `{name}` | {keys or '-'} | {doc} |")
    return "\n".join(rows)
