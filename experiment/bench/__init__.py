"""The benchmarks of ``hmi-bench`` (:mod:`experiment.bench.registry`), one module each, their
shared pieces (:mod:`~experiment.bench.stats`, :mod:`~experiment.bench.samples`,
:mod:`~experiment.bench.site_loop`) and the bare-stack baseline :mod:`~experiment.bench.idle_loop`."""
