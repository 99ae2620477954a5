"""What the command line does before anything else: imports that every start paid for and no command uses
are deferred to their first use.

* **numpy's rarely used subpackages.** scipy 1.17's array-API layer (``scipy._lib.array_api_compat.numpy``,
  imported with ``scipy.sparse``) copies every attribute of numpy, and numpy imports a subpackage the
  first time its attribute is read: so every ``plan`` imported numpy.f2py, numpy.testing, numpy.ma and
  numpy.polynomial, about 0.13 s of a 1.3 s command on fig6, without using any of them.
  ``defer_numpy_subpackages`` puts each of them in place as a module that the standard library's
  ``importlib.util.LazyLoader`` executes on its first attribute access: copying the module object does
  not load it, using it does (matplotlib's numpy.ma, for instance, in the painter).
* **scipy.sparse.linalg and scipy.linalg.** ``scipy.sparse.csgraph`` (Dijkstra, the bipartite matching)
  imports its ``laplacian`` from ``scipy.sparse.csgraph._laplacian``, which imports
  ``scipy.sparse.linalg`` and with it ``scipy.linalg``: 0.06-0.1 s of every plan here, for a function
  gcs-planner never calls. ``defer_csgraph_laplacian`` registers a stand-in for that one module whose
  ``laplacian`` (and any other attribute) loads the real module from scipy's own file on first use and
  then puts the real function in place.

Only the console entry point (``cli.run``) does this, never an import of the library;
``GCS_PLANNER_LAZY_IMPORTS=0`` (or the older ``GCS_PLANNER_LAZY_NUMPY=0``) switches both off.
"""

from __future__ import annotations

import importlib.util
import os
import sys
import types
from pathlib import Path

DEFERRED = ("f2py", "testing", "ma", "polynomial")
ENV_SWITCH = "GCS_PLANNER_LAZY_IMPORTS"
OLD_ENV_SWITCH = "GCS_PLANNER_LAZY_NUMPY"  # the name of the switch when it covered numpy alone
LAPLACIAN = "scipy.sparse.csgraph._laplacian"


def enabled() -> bool:
    """Deferring is on unless GCS_PLANNER_LAZY_IMPORTS (or GCS_PLANNER_LAZY_NUMPY) is "0"."""
    return all(os.environ.get(name, "1") != "0" for name in (ENV_SWITCH, OLD_ENV_SWITCH))


def defer_unused_imports() -> list[str]:
    """Everything this module defers (see its docstring); returns the modules now deferred."""
    return defer_numpy_subpackages() + ([LAPLACIAN] if defer_csgraph_laplacian() else [])


def defer_numpy_subpackages() -> list[str]:
    """Make numpy's DEFERRED subpackages that are not loaded yet lazy; returns the ones made lazy."""
    if not enabled():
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


def defer_csgraph_laplacian() -> bool:
    """Register the stand-in for scipy.sparse.csgraph._laplacian (see the module docstring), unless
    scipy.sparse.csgraph is imported already or scipy has no such file; True when registered."""
    if not enabled() or LAPLACIAN in sys.modules or "scipy.sparse.csgraph" in sys.modules:
        return False
    try:
        spec = importlib.util.find_spec("scipy")  # the top-level package's location, without importing it
        path = Path(spec.origin).parent / "sparse" / "csgraph" / "_laplacian.py" if spec and spec.origin else None
    except (ImportError, ValueError):
        return False
    if path is None or not path.is_file():
        return False
    stand_in = types.ModuleType(LAPLACIAN, "Stand-in for scipy's module until its first use (gcs_planner.cli.startup).")
    real: list[types.ModuleType] = []

    def load() -> types.ModuleType:
        if not real:
            spec = importlib.util.spec_from_file_location(LAPLACIAN, path)
            module = importlib.util.module_from_spec(spec)
            sys.modules[LAPLACIAN] = module
            try:
                spec.loader.exec_module(module)
            except BaseException:
                sys.modules[LAPLACIAN] = stand_in
                raise
            real.append(module)
            csgraph = sys.modules.get("scipy.sparse.csgraph")
            if csgraph is not None:  # the package's names now the real ones
                csgraph._laplacian = module
                if getattr(csgraph, "laplacian", None) is laplacian:
                    csgraph.laplacian = module.laplacian
        return real[0]

    def laplacian(*args, **kwargs):
        return load().laplacian(*args, **kwargs)

    def other(name: str):  # anything else: the real module's (PEP 562); the import system's probes
        if name.startswith("__"):  # (__path__, __spec__ ...) must not load it
            raise AttributeError(name)
        return getattr(load(), name)

    stand_in.laplacian = laplacian
    stand_in.__getattr__ = other
    sys.modules[LAPLACIAN] = stand_in
    return True
