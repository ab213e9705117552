"""Kinema's benchmark suite: side-by-side performance runs that print ratios.

``python -m benchmarks`` (or ``kinema bench``) runs every row; ``--smoke`` runs tiny sizes
and only checks that every row reports a finite, positive figure. Modules named
``bench_*.py`` in this package are imported automatically and register rows with
:func:`benchmarks.runner.benchmark`.
"""

from .runner import Bench, Row, Timing, benchmark

__all__ = ["Bench", "Row", "Timing", "benchmark"]
