"""Measurements of the stack, not part of it: ``drive bench loop``'s harness (``perf``, the
transport's far end ``echo``) and scripts run on their own (soak, Pareto fronts, noise sweep,
drive limits, several axes, SecOC, dashboard, commissioning table).

Nothing in ``drive``, ``can_protocol`` or ``sim_backend`` imports this package.
"""
