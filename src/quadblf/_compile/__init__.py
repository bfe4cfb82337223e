"""Compiling: quadblf's one home for numba.

Owns the jit decorators (:mod:`.jit`), the specialisation of the time loop and
the batch kernel for one controller (:mod:`.specialize`), the one thread-safe
cache of compiled copies, the compile progress notice (:mod:`.progress`) and the
warm-up that compiles ahead of a command (:mod:`.warmup`).

``jit`` and ``specialize`` sit below every other layer (the model, references,
controllers and simulators are written with their decorators) and may import
nothing of quadblf's but each other and ``quadblf.errors``; ``progress`` and
``warmup`` orchestrate compiles of the controllers and simulators, and so may
import them (tests/test_import_graph.py holds every module to its layer).
"""
