"""The benchmarks, kept out of the product: they start the product's processes and measure
them from outside (/proc, the status channel, the bag, a profiler wrapper around a node).

``python -m bench`` runs them all and writes docs/benchmarks.md; ``bench.ring`` and
``bench.skeleton`` are the middleware probes they compare with.
"""
