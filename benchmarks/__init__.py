"""The project's benchmarks, each a package run with ``python -m``; e.g.
``python -m benchmarks.quality`` compares consolidation results with
classical methods on cases with a known ground truth."""
