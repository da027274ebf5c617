"""Benchmarks of the engine: ``quality`` compares consolidation results with
classical methods on cases with a known ground truth (``python -m
benchmarks.quality``)."""
