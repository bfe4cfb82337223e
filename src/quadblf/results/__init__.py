"""Results: what a run leaves, how it is measured and how it is stored.

Owns the run statuses (:mod:`.status`), the metrics computed from a time series
(:mod:`.metrics`) and inside the compiled loop (:mod:`.online`), and the result
objects themselves.

May import: the model (its bounds and parameters), ``quadblf.errors``,
``quadblf._names``, ``quadblf._layout`` and ``quadblf._compile.jit``; never the
simulators, which import it.
"""
