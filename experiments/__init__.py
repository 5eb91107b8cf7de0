"""Experiment runners, one module per thesis result (the ``harness-experiments`` distribution).

Each module registers ``run(config) -> Path`` with
:func:`harness.config.register_experiment` and is declared as an entry point in
``experiments/pyproject.toml``, so ``harness run`` imports only the module of the
kind it runs. Runners wire library stages to reports; no analysis lives here.
"""
