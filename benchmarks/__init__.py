"""Benchmark scripts: each prints its figures (medians, ratios measured side by side in one run, the run's dgemm
rate) and can draw a plot. Run one as ``python -m benchmarks.NAME`` from the checkout or as
``gnnmpc-lite bench NAME``; ``--help`` lists its options. Installed with the package (``pip install -e .``) so
``import benchmarks.NAME`` works without editing ``sys.path``.
"""
