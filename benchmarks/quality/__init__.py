"""Quality benchmarks: the engine's results measured against a known ground truth.

* ``python -m benchmarks.quality``: the cases, the engine and the classical
  methods (CGAL's WLOP, EAR, bilateral, jet), the report (README.md here).
* ``python -m benchmarks.quality.families``: the shape families (FAMILIES.md)
  (planar, machined, filleted, thin, smooth, real), FAMILIES.md here.
* ``python -m benchmarks.quality.curve``: learning curves, quality against training time.
* ``python -m benchmarks.quality.label_check``: sharp labels against the true edges.
* ``python -m benchmarks.quality.sweep``: the settings sweep behind the CGAL baselines' settings.
* ``python -m benchmarks.quality.cube_curve``: a learning curve on a noisy cube,
  whose surface is exact.
"""
