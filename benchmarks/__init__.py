"""
The performance benchmarks of sb3-crar, run as modules from the repository root: ``python -m benchmarks.bench``
(every section, see :mod:`benchmarks.bench`), or one table alone (``python -m benchmarks.step``,
``python -m benchmarks.layers``, ``python -m benchmarks.planning_baseline``).
"""
