"""Benchmarks: ``mapless bench sim|train|replay|latency``.

One home for every benchmark, above all four layers: a benchmark may import any of them (the
peers it compares against too), and nothing in ``runtime/``, ``sim/``, ``train/`` or ``export/``
imports a benchmark. The timing kernel that the robot itself runs stays in ``mapless.runtime``.
"""
