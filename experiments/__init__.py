"""Experiment runners, one module per thesis result; importing this registers them all.

Each module registers ``run(config) -> Path`` with
:func:`harness.config.register_experiment`. No math lives here.
"""

from experiments import (
    all,  # noqa: F401
    exceptions,  # noqa: F401
    fig56_57,  # noqa: F401
    fig60_62,  # noqa: F401
    fig63_64,  # noqa: F401
    fig65,  # noqa: F401
    fig66,  # noqa: F401
    hierarchy,  # noqa: F401
    solve,  # noqa: F401
    table4,  # noqa: F401
)
