"""Benchmarks that print their figures (run with ``python -m bench.<name>``; see bench/README.md).

Speed targets live here, not in timed unit tests: the machines this runs on are
shared and noisy, so each benchmark measures the ratios it reports within one run.
"""

__all__: list[str] = []
