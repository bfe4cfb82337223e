"""The simulators: one compiled time loop serving single runs, batches and the GPU.

Owns :func:`~quadblf.sim.single.simulate` (one run, :mod:`.single`),
:func:`~quadblf.sim.batch.simulate_batch` and
:func:`~quadblf.sim.batch.simulate_arrays` (many runs on CPU threads,
:mod:`.batch`) and the CUDA backend (:mod:`.gpu`), all running the compiled
time loop of :mod:`.kernel`, whose arguments travel as the typed bundles of
:mod:`.bundles`.

May import: the model, references, control, results and ``quadblf._compile``'s
``jit`` and ``specialize``. It is imported by the envs, sweeps, tune,
experiments and the CLI, never by the layers below.
"""
