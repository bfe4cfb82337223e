"""The numba decorators of the compiled hot path.

``kernel`` compiles the pure array functions (dynamics, references, control
laws, integrator stages). They never allocate, so they are compiled without
numba's reference counting (NRT): a call with array arguments then costs a
plain function call. With reference counting, each array argument of a call
that LLVM does not inline costs two atomic operations, and in a 1 kHz RK4
loop those dominated the arithmetic (the plant derivative took 77 ns instead
of 19 ns). The caller keeps its arrays alive for the duration of the call, so
nothing is freed early.

``inline_kernel`` is ``kernel`` inlined by numba into its (compiled)
callers: for the integrator's stage functions, which LLVM finds too large to
inline, while passing their dozen arrays (seven machine words each) at every
RK4 stage cost more than their arithmetic. Called from Python they behave
like ``kernel``.

``engine`` compiles the functions that allocate (the simulation loops); they
keep NRT.

Both keep IEEE semantics (no ``fastmath``) and numpy's error model (division
by zero gives inf/nan, as in NumPy, instead of raising), and cache their
machine code next to the sources.
"""

from __future__ import annotations

from typing import Any

import numba
from numba.core.cpu import CPUTargetOptions

# ``_nrt`` is a numba target option (numba.core.cpu.CPUTargetOptions); should a
# numba release drop it, the kernels still compile, only with reference counting.
_NO_REFCOUNT: dict[str, Any] = {"_nrt": False} if hasattr(CPUTargetOptions, "_nrt") else {}

kernel = numba.njit(cache=True, error_model="numpy", **_NO_REFCOUNT)
engine = numba.njit(cache=True, error_model="numpy")
inline_kernel = numba.njit(cache=True, error_model="numpy", inline="always", **_NO_REFCOUNT)

__all__ = ["kernel", "engine", "inline_kernel"]
