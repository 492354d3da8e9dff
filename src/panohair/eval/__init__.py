"""Evaluation: the metrics of the paper and of this project, defined once.

:mod:`panohair.eval.metrics` holds the one definition of every reported figure (hair IoU,
L_proj, L_tan, 3D angle, Chamfer) used alike by ``panohair eval``, the tests and the benchmarks,
plus :class:`~panohair.eval.metrics.EvalFigures` and a paper-style Markdown table.
"""
