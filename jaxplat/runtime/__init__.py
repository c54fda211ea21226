"""Process and execution runtime: threads, batching, multi-process runs, provenance.

* :mod:`~jaxplat.runtime.process` -- BLAS threads, progress bar, watchdog (entry-point helpers);
* :mod:`~jaxplat.runtime.xla` -- ``configure()``: the one-thread XLA pool (vmap LAPACK deadlock);
* :mod:`~jaxplat.runtime.batching` -- ``run_batched`` over samples and devices;
* :mod:`~jaxplat.runtime.distributed` -- ``join()`` a multi-process (``jax.distributed``) run;
* :mod:`~jaxplat.runtime.provenance` -- the versions and git revision of a run.

Imports nothing of the numerical core.  Import each module at its path
(``from jaxplat.runtime import process``); this package re-exports nothing.
"""
