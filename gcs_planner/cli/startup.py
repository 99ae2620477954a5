"""What the command line does before anything else: numpy's rarely used subpackages loaded lazily.

scipy 1.17's array-API layer (``scipy._lib.array_api_compat.numpy``, imported with ``scipy.sparse``)
copies every attribute of numpy, and numpy imports a subpackage the first time its attribute is read:
so every ``plan`` imported numpy.f2py, numpy.testing, numpy.ma and numpy.polynomial, about 0.13 s of a
1.3 s command on fig6, without using any of them. ``defer_numpy_subpackages`` puts each of them in
place as a module that the standard library's ``importlib.util.LazyLoader`` executes on its first
attribute access: copying the module object does not load it, using it does (matplotlib's numpy.ma,
for instance, in the painter). Only the console entry point (``cli.run``) does this, never an import of
the library; ``GCS_PLANNER_LAZY_NUMPY=0`` switches it off.
"""

from __future__ import annotations

import importlib.util
import os
import sys

DEFERRED = ("f2py", "testing", "ma", "polynomial")
ENV_SWITCH = "GCS_PLANNER_LAZY_NUMPY"


def defer_numpy_subpackages() -> list[str]:
    """Make numpy's DEFERRED subpackages that are not loaded yet lazy; returns the ones made lazy."""
    if os.environ.get(ENV_SWITCH, "1") == "0":
        return []
    import numpy

    made = []
    for name in DEFERRED:
        full = f"numpy.{name}"
        if full in sys.modules or name in vars(numpy):
            continue
        try:
            spec = importlib.util.find_spec(full)
            if spec is None or not hasattr(spec.loader, "exec_module"):
                continue
            spec.loader = importlib.util.LazyLoader(spec.loader)
            module = importlib.util.module_from_spec(spec)
            sys.modules[full] = module
            spec.loader.exec_module(module)
        except Exception:  # noqa: BLE001 - any surprise: numpy's own import on first use, as without this
            sys.modules.pop(full, None)
            continue
        setattr(numpy, name, module)
        made.append(full)
    return made
