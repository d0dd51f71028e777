"""Batch experiments: the paper's validation (individual baselines against three communication levels) and more.

    srs experiment --world campus --origins A,B,C --episodes 3 --out results/quick
    srs report results/quick

`setups` says what an experiment runs (setups, ablations as config overrides, episode specs and
their config), `episode` runs one episode in process, `runner` a whole plan (in parallel, or
through the real services with ``--live``: `live`), `records` reads and writes the results
folder, `metrics` holds the pure metric functions (E[T], fluency, the physical limit),
`baselines` the robot-only comparison explorers (nearest frontier, greedy next-best-view) and
`report` turns a results folder into report.md with tables and plots. docs/experiments.md states
every definition.
"""
