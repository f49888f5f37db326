"""Hardening campaigns against a running site: the fuzzer (:mod:`~experiment.hardening.fuzz`), the
flood (:mod:`~experiment.hardening.flood`) and the lightweight fleet of ``hmi-bench fleet``
(:mod:`~experiment.hardening.fleet`)."""
