"""Results: what a run leaves, how it is measured and how it is stored.

Owns the run statuses (:mod:`.status`), the metrics computed from a time series
(:mod:`.metrics`) and inside the compiled loop (:mod:`.online`), and the result
objects themselves.

May import: the foundation (``quadblf.errors``, ``quadblf._names``,
``quadblf._layout``, ``quadblf.files``, ``quadblf._compile.jit``), the model, the
references and the controllers (a saved run names its controller, whose
diagnostics it reads back); never the simulators, which import it.
"""
