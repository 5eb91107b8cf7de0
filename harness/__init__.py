"""Face cluster radiosity projected-area bounds, measured (Willmott 2000, ch. 4).

The front door (:mod:`harness.api`); names load on first use, so ``import
harness`` stays cheap::

    import harness
    m = harness.load("dragon_100k")                # a MeasuredMesh
    ex = m.exceptions(directions=484, estimator="centroid")
    ex.table, ex.clusters                           # Table 4 row, per-cluster frame
    areas = m.areas(484, estimators=["supa", "nupa", "centroid"])   # (C, D) arrays
    result = harness.solve("configs/scenes/cornell.toml")

Subpackages and modules (``harness.vpa``, ``harness.radiosity`` …) are the
library's stages; ``docs/`` describes them.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

#: Public name -> module that defines it (imported on first access, PEP 562).
_EXPORTS = {
    "MeasuredMesh": "harness.api",
    "Exceptions": "harness.api",
    "Comparison": "harness.api",
    "load": "harness.api",
    "solve": "harness.api",
    "reference": "harness.api",
    "compare": "harness.api",
    "run": "harness.api",
    "save_hierarchy": "harness.api",
    "load_config": "harness.config",
    "load_scene": "harness.radiosity.scene",
    "load_mesh": "harness.mesh",
    "sphere_directions": "harness.directions",
    "HarnessError": "harness.errors",
    "ModelNotFound": "harness.errors",
}

__all__ = [
    "Comparison",
    "Exceptions",
    "HarnessError",
    "MeasuredMesh",
    "ModelNotFound",
    "__version__",
    "compare",
    "load",
    "load_config",
    "load_mesh",
    "load_scene",
    "reference",
    "run",
    "save_hierarchy",
    "solve",
    "sphere_directions",
]

if TYPE_CHECKING:
    from harness.api import (
        Comparison,
        Exceptions,
        MeasuredMesh,
        compare,
        load,
        reference,
        run,
        save_hierarchy,
        solve,
    )
    from harness.config import load_config
    from harness.directions import sphere_directions
    from harness.errors import HarnessError, ModelNotFound
    from harness.mesh import load_mesh
    from harness.radiosity.scene import load_scene


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'harness' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})
