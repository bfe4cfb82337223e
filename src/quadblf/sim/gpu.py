"""The CUDA backend of the batch simulator: one GPU thread per run, from the CPU kernels' code.

``simulate_batch(..., backend="cuda")`` and ``simulate_arrays(...,
backend="cuda")`` run here. Nothing of the simulation is written twice: the
GPU kernel (:func:`_cuda_batch_kernel`) is a few lines that give each thread
its run's rows and work arrays and call the controller's copy of the CPU
time loop (:func:`quadblf.sim.kernel.run_loop_for`, the ``_run_loop`` that
:func:`~quadblf.sim.kernel.run_kernel` wraps), bound to the controller's law
by the same :func:`quadblf._compile.specialize.instantiate` that makes the CPU
copies. numba-cuda compiles a CPU-jitted function called from a CUDA kernel
as a device function from its Python source (its ``py_func``), and so, one
call at a time, the integrator, plant, references, wind, noise, law, online
metrics and status checks.

What a thread keeps where:

* its plant, controller, reference and bound vectors, the loop's work array
  and the metric accumulators in thread-local arrays (about 8.5 KB a run:
  per-thread local memory, which the GPU interleaves across threads);
* the U1 ring buffer of the steady-state window (``2 x (steady_last/dt + 3)``
  values, 16 KB at the defaults) in global memory laid out run-minor, so
  that the threads of a warp touch consecutive addresses;
* recorded runs (``record=``) their signal-major record and a chunk buffer.

Runs are sent to the GPU in chunks of at most ``chunk_size`` runs (default
131 072, lowered to what half the device's free memory holds), so a million
runs go in a handful of launches. See ``docs/gpu.md`` for the agreement to
expect with the CPU backend.
"""

from __future__ import annotations

import contextlib
import importlib.util
import math
from collections.abc import Iterator
from typing import Any

import numpy as np

from .. import _layout as L
from .._compile.cache import compiled
from .._compile.specialize import instantiate
from ..errors import BackendUnavailableError
from ..results import table as MT
from ..results.online import ring_size
from .bundles import BatchRows, BatchWrites, Outputs, Steps, Vectors, Work
from .kernel import _CHUNK, _W_ROWS, _W_WIDTH, run_loop_for

__all__ = [
    "missing",
    "require_cuda",
    "compile_ptx",
    "simulate_groups",
    "DEFAULT_CHUNK",
    "THREADS_PER_BLOCK",
]

DEFAULT_CHUNK = 1 << 17
"""Most runs sent to the GPU in one launch (lowered to fit the device's memory)."""

THREADS_PER_BLOCK = 128
"""Threads (runs) per CUDA block."""

# literal shapes of the thread-local arrays: numba-cuda wants integer literals,
# which the kernel's own module globals are (another module's attributes are not)
_WR = _W_ROWS
_WW = _W_WIDTH
_NA = L.NA
_NM = MT.NM
_NP = L.NP
_NC = L.NC
_NR = L.NR
_NB = 12
_REC_XC = L.REC_XC
_C_NXC = L.C_NXC

cuda: Any = None  # numba.cuda, bound into the kernel's copies (see _kernel_for)
_run_loop: Any = None  # stand-in: the controller's copy of quadblf.sim.kernel._run_loop

INSTALL_HINT = "pip install 'quadblf[cuda]'"


def missing() -> str | None:
    """What this machine lacks for the CUDA backend, in words; None if nothing.

    In order: numba-cuda (the ``cuda`` extra), a CUDA driver, a CUDA
    device. With ``NUMBA_ENABLE_CUDASIM=1`` (numba-cuda's simulator, which
    runs kernels as Python) nothing is missing.
    """
    if importlib.util.find_spec("numba_cuda") is None:
        return f"numba-cuda, which is not installed ({INSTALL_HINT})"
    from numba import cuda as nbcuda
    from numba.core import config

    if getattr(config, "ENABLE_CUDASIM", False):
        return None
    from numba.cuda.cudadrv.error import CudaSupportError

    try:
        n = len(nbcuda.gpus)
    except CudaSupportError as exc:
        text = " ".join(str(exc).split())
        if "cannot be found" in text or "driver library" in text:
            return "a CUDA driver (no NVIDIA driver library was found on this machine)"
        return f"a working CUDA driver and device (the driver failed to start: {text[:160]})"
    if n == 0:
        return "a CUDA device (the NVIDIA driver found none)"
    return None


def require_cuda() -> Any:
    """numba.cuda, once it is known to work here.

    Raises
    ------
    BackendUnavailableError
        Naming what is missing (:func:`missing`).
    """
    why = missing()
    if why is not None:
        raise BackendUnavailableError("backend", "cuda", f"a machine with {why}; or backend='cpu'")
    from numba import cuda as nbcuda

    return nbcuda


# ---------------------------------------------------------------------------
# the kernel (a template: _run_loop is bound per controller)
# ---------------------------------------------------------------------------


def _cuda_batch_kernel(
    rows: BatchRows,
    steps: Steps,
    tol: float,
    steady_last: float,
    writes: BatchWrites,
    bufs: Any,
    RING: Any,
) -> None:
    """Integrate run ``cuda.grid(1)`` of a chunk (rows of every array; see ``run_kernel``).

    ``writes.slot[j] >= 0``: the run is recorded into ``writes.recs[slot[j]]``
    through the chunk buffer ``bufs[slot[j]]``. ``RING[:, :, j]``: its U1 ring
    buffer.
    """
    j = cuda.grid(1)
    if j >= rows.P.shape[0]:
        return
    W = cuda.local.array((_WR, _WW), np.float64)
    for a in range(_WR):
        for b in range(_WW):
            W[a, b] = 0.0
    acc = cuda.local.array(_NA, np.float64)
    for a in range(_NA):
        acc[a] = 0.0
    m = cuda.local.array(_NM, np.float64)
    p = cuda.local.array(_NP, np.float64)
    for a in range(_NP):
        p[a] = rows.P[j, a]
    c = cuda.local.array(_NC, np.float64)
    for a in range(_NC):
        c[a] = rows.C[j, a]
    r = cuda.local.array(_NR, np.float64)
    for a in range(_NR):
        r[a] = rows.R[j, a]
    bounds = cuda.local.array(_NB, np.float64)
    for a in range(_NB):
        bounds[a] = rows.B[j, a]
    ring = RING[:, :, j]
    for a in range(ring.shape[0]):
        for b in range(ring.shape[1]):
            ring[a, b] = 0.0
    nxc = int(c[_C_NXC])
    s = writes.slot[j]
    rec = writes.recs[max(s, 0), : _REC_XC + nxc, :]
    if s < 0:
        rec = rec[:, :0]
    buf = bufs[max(s, 0), :, : _REC_XC + nxc]
    out = _run_loop(
        Vectors(p, c, r, rows.WIND[max(rows.wind_index[j], 0)]),
        rows.Y0[j],
        steps,
        Outputs(rec, m, bounds, tol, steady_last),
        Work(W, buf, acc, ring),
    )
    for a in range(_NM):
        writes.met[j, a] = m[a]
    writes.n_rec[j] = out[1]


def kernel_signature() -> Any:
    """The types :func:`_cuda_batch_kernel` is launched with (for :func:`compile_ptx`): those
    numba gives arguments of the shapes :func:`simulate_groups` passes."""
    import numba

    f2 = np.zeros((1, 1))
    f3 = np.zeros((1, 1, 1))
    i1 = np.zeros(1, dtype=np.int64)
    args = (
        BatchRows(f2, f2, f2, f2, f2, f3, i1),
        Steps(1e-3, 1, 1, 1, 1.0),
        1.0,
        1.0,
        BatchWrites(i1, f3, f2, i1),
        f3,
        f3,
    )
    return numba.types.void(*(numba.typeof(a) for a in args))


def _kernel_copy(kernels: Any, nbcuda: Any) -> Any:
    """The kernel template bound to one controller's time loop (a plain function)."""
    copies = instantiate(
        globals(),
        ("_cuda_batch_kernel",),
        {"_run_loop": run_loop_for(kernels), "cuda": nbcuda},
        kernels.tag,
    )
    return copies["_cuda_batch_kernel"]


def _kernel_for(kernels: Any) -> Any:
    """The CUDA kernel of one controller, compiled for the device on its first launch."""

    def make() -> Any:
        nbcuda = require_cuda()
        return nbcuda.jit(_kernel_copy(kernels, nbcuda))

    return compiled((__name__, kernels.tag), make)


class _TargetCC:
    """A stand-in for the current device, giving only its compute capability."""

    def __init__(self, cc: tuple[int, int]) -> None:
        self.compute_capability = cc


@contextlib.contextmanager
def _compute_capability(cc: tuple[int, int]) -> Iterator[None]:
    """Let numba-cuda type device-function calls for ``cc`` without a device.

    numba-cuda 0.30 asks the current device for its compute capability when
    it compiles a device function called by the function being compiled,
    even inside ``compile_ptx`` (which otherwise needs no driver): its
    dispatcher module's ``get_current_device`` is replaced for the duration.
    """
    import numba.cuda.dispatcher as dispatcher

    saved = dispatcher.get_current_device
    dispatcher.get_current_device = lambda: _TargetCC(cc)
    try:
        yield
    finally:
        dispatcher.get_current_device = saved


def compile_ptx(controller: Any, cc: tuple[int, int] = (9, 0), reference: Any = None) -> str:
    """PTX of a controller's CUDA batch kernel for compute capability ``cc``.

    Needs numba-cuda (with its NVVM, from the ``cuda`` extra) but neither a
    GPU nor a driver: this is how CI checks that every controller's
    simulator compiles for the GPU.

    Parameters
    ----------
    controller : str or Controller class
        A registered controller.
    cc : (int, int)
        Target compute capability, e.g. ``(9, 0)`` for the H100.
    reference : Reference class, optional
        A reference from outside the package: the kernel with its ``eval``
        bound in (``Controller.kernels``); default the built-in references'.

    Returns
    -------
    str
        The PTX module.

    Notes
    -----
    The device functions compiled here stay attached to the CPU kernels of
    the process (numba-cuda keeps one per CPU function); their code does not
    depend on ``cc`` (no fastmath), only the final PTX does.
    """
    if importlib.util.find_spec("numba_cuda") is None:
        why = f"numba-cuda for compile_ptx, which is not installed ({INSTALL_HINT})"
        raise BackendUnavailableError("backend", "cuda", why)
    from numba import cuda as nbcuda

    from ..control import registry

    cls = registry.get(controller) if isinstance(controller, str) else controller
    fn = _kernel_copy(cls.kernels(reference), nbcuda)
    with _compute_capability(tuple(cc)):  # type: ignore[arg-type]
        ptx, _ = nbcuda.compile_ptx(fn, kernel_signature(), cc=tuple(cc))
    return str(ptx)


# ---------------------------------------------------------------------------
# host side
# ---------------------------------------------------------------------------


def _chunk_runs(nbcuda: Any, chunk_size: int | None, per_run_bytes: float) -> int:
    """Runs per launch: ``chunk_size`` or the default, within half the device's free memory."""
    from numba.core import config

    chunk = int(chunk_size) if chunk_size else DEFAULT_CHUNK
    if getattr(config, "ENABLE_CUDASIM", False):  # the simulator's memory is the host's
        return chunk
    free = nbcuda.current_context().get_memory_info()[0]
    return max(1, min(chunk, int(0.5 * free / per_run_bytes)))


def simulate_groups(
    groups: list[tuple[Any, Any, np.ndarray]],
    rows: BatchRows,
    steps: Steps,
    tol: float,
    steady_last: float,
    writes: BatchWrites,
    *,
    chunk_size: int | None = None,
) -> None:
    """Run checked, stacked batch inputs on the GPU (what ``simulate_arrays`` does on cores).

    Arguments as the CPU batch kernel's; ``writes.met``, ``writes.n_rec`` and the
    recorded slots of ``writes.recs`` are filled in place. ``chunk_size``: most
    runs per launch.
    """
    nbcuda = require_cuda()
    n_ring = int(ring_size(steady_last, steps.dt))
    width = writes.recs.shape[1]
    per_run = 8.0 * (2 * n_ring + L.NP + L.NC + L.NR + rows.Y0.shape[1] + 12 + MT.NM + 3)
    per_run += 8.0 * 3 * rows.WIND.shape[1]
    chunk = _chunk_runs(nbcuda, chunk_size, per_run)
    for cls, ref, index in groups:
        kernel = _kernel_for(cls.kernels(ref))
        for first in range(0, index.size, chunk):
            idx = index[first : first + chunk]
            _launch(kernel, nbcuda, rows, steps, tol, steady_last, writes, idx, n_ring, width)


def _as_kernel_arguments(bundle: Any) -> Any:
    """``bundle`` as the kernel should receive it: itself on a GPU (numba-cuda passes a
    tuple of device arrays field by field); under numba-cuda's simulator, its device
    arrays wrapped as the simulator wraps a kernel's array arguments (it does not look
    inside tuples, and its bare device arrays index differently from arrays in a kernel).
    """
    from numba.core import config

    if not getattr(config, "ENABLE_CUDASIM", False):
        return bundle
    from numba.cuda.simulator.cudadrv.devicearray import (
        FakeCUDAArray,
        FakeWithinKernelCUDAArray,
    )

    return type(bundle)(
        *(FakeWithinKernelCUDAArray(a) if isinstance(a, FakeCUDAArray) else a for a in bundle)
    )


def _launch(
    kernel: Any,
    nbcuda: Any,
    rows: BatchRows,
    steps: Steps,
    tol: float,
    steady_last: float,
    writes: BatchWrites,
    idx: np.ndarray,
    n_ring: int,
    width: int,
) -> None:
    """One launch of ``kernel`` over the runs ``idx``, its outputs copied into ``writes``."""
    m = idx.size
    s = writes.slot[idx]
    recorded = np.nonzero(s >= 0)[0]
    local_slot = np.full(m, -1, dtype=np.int64)
    local_slot[recorded] = np.arange(recorded.size)
    n_slots = max(recorded.size, 1)
    d_recs = nbcuda.device_array((n_slots, width, writes.recs.shape[2] if recorded.size else 0))
    d_bufs = nbcuda.device_array((n_slots, _CHUNK if recorded.size else 1, width))
    wi = rows.wind_index[idx]
    used = np.unique(wi[wi >= 0])
    if used.size:
        w = np.ascontiguousarray(rows.WIND[used])
        li = np.where(wi >= 0, np.searchsorted(used, wi), -1).astype(np.int64)
    else:
        w = np.zeros((1, 1, 3))
        li = np.full(m, -1, dtype=np.int64)
    d_met = nbcuda.device_array((m, MT.NM))
    d_nrec = nbcuda.device_array(m, dtype=np.int64)
    d_ring = nbcuda.device_array((2, n_ring, m))

    def dev(a: np.ndarray) -> Any:
        return nbcuda.to_device(np.ascontiguousarray(a[idx]))

    d_rows = BatchRows(
        dev(rows.P), dev(rows.C), dev(rows.R), dev(rows.Y0), dev(rows.B),
        nbcuda.to_device(w), nbcuda.to_device(li),
    )  # fmt: skip
    d_writes = BatchWrites(nbcuda.to_device(local_slot), d_recs, d_met, d_nrec)
    blocks = math.ceil(m / THREADS_PER_BLOCK)
    d_rows, d_writes = _as_kernel_arguments(d_rows), _as_kernel_arguments(d_writes)
    kernel[blocks, THREADS_PER_BLOCK](d_rows, steps, tol, steady_last, d_writes, d_bufs, d_ring)
    writes.met[idx] = d_met.copy_to_host()
    writes.n_rec[idx] = d_nrec.copy_to_host()
    if recorded.size:
        writes.recs[s[recorded]] = d_recs.copy_to_host()
