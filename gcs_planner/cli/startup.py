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

* **scipy.special's package.** network/clothoid.py uses one function of it, ``fresnel``, a ufunc of the
  compiled ``scipy.special._ufuncs``; the package's ``__init__`` also builds scipy's array-API wrappers of
  every special function (``_support_alternative_backends``): 0.06-0.07 s of every plan, against
  0.012 s for the compiled module alone. ``defer_scipy_special`` registers a stand-in for the package
  that gives ``fresnel`` from ``_ufuncs`` (scipy.special's own object: its ``fresnel`` is that ufunc)
  and loads the real package from scipy's file the first time anything else is asked of it.

Only the console entry point (``cli.run``) does this, never an import of the library;
``GCS_PLANNER_LAZY_IMPORTS=0`` (or the older ``GCS_PLANNER_LAZY_NUMPY=0``) switches all of them off.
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
SPECIAL = "scipy.special"
SPECIAL_FROM_UFUNCS = ("fresnel",)  # the names gcs-planner takes from scipy.special: ufuncs of its _ufuncs


def enabled() -> bool:
    """Deferring is on unless GCS_PLANNER_LAZY_IMPORTS (or GCS_PLANNER_LAZY_NUMPY) is "0"."""
    return all(os.environ.get(name, "1") != "0" for name in (ENV_SWITCH, OLD_ENV_SWITCH))


def defer_unused_imports() -> list[str]:
    """Everything this module defers (see its docstring); returns the modules now deferred."""
    return (defer_numpy_subpackages() + ([LAPLACIAN] if defer_csgraph_laplacian() else [])
            + ([SPECIAL] if defer_scipy_special() else []))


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


def defer_scipy_special() -> bool:
    """Register the stand-in for the scipy.special package (see the module docstring), unless it is
    imported already or scipy has no such package; True when registered."""
    if not enabled() or SPECIAL in sys.modules:
        return False
    try:
        spec = importlib.util.find_spec("scipy")  # the top-level package's location, without importing it
        where = Path(spec.origin).parent / "special" if spec and spec.origin else None
    except (ImportError, ValueError):
        return False
    if where is None or not (where / "__init__.py").is_file():
        return False

    def package_spec():
        return importlib.util.spec_from_file_location(SPECIAL, where / "__init__.py",
                                                      submodule_search_locations=[str(where)])

    stand_in = types.ModuleType(SPECIAL, "Stand-in for scipy's package until its first use (gcs_planner.cli.startup).")
    stand_in.__path__ = [str(where)]  # its compiled modules import as usual, beneath it
    stand_in.__spec__ = package_spec()
    stand_in.__file__ = str(where / "__init__.py")
    stand_in.__package__ = SPECIAL
    real: list[types.ModuleType] = []

    def load() -> types.ModuleType:
        if not real:
            spec = package_spec()
            module = importlib.util.module_from_spec(spec)
            sys.modules[SPECIAL] = module
            try:
                spec.loader.exec_module(module)  # its "from . import _ufuncs" finds the module loaded below
            except BaseException:
                sys.modules[SPECIAL] = stand_in
                raise
            real.append(module)
            scipy = sys.modules.get("scipy")
            if scipy is not None:
                scipy.special = module
        return real[0]

    def other(name: str):  # PEP 562: every name the stand-in does not hold
        if name.startswith("__"):  # the import system's probes must not load the package
            raise AttributeError(name)
        if name in SPECIAL_FROM_UFUNCS and not real:
            return getattr(importlib.import_module(SPECIAL + "._ufuncs"), name)
        return getattr(load(), name)

    stand_in.__getattr__ = other
    sys.modules[SPECIAL] = stand_in
    return True
