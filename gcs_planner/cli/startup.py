"""What the command line does before anything else: imports that every start paid for and no command
uses are deferred to their first use. Only deferrals that ``bench/bench_startup.py`` shows worth at
least 10 % of ``plan``'s wall time on fig6 are made, and ``tests/test_cli_startup.py`` fails when a new
numpy or scipy stops them from working.

* **numpy's rarely used subpackages.** scipy's array-API layer (``scipy._lib.array_api_compat.numpy``,
  imported with ``scipy.sparse``) copies every attribute of numpy, and numpy imports a subpackage the
  first time its attribute is read: so every ``plan`` imported numpy.f2py, numpy.testing, numpy.ma and
  numpy.polynomial without using any of them. ``defer_numpy_subpackages`` puts each of them in place as
  a module that the standard library's ``importlib.util.LazyLoader`` executes on its first attribute
  access: copying the module object does not load it, using it does.
* **scipy.sparse.csgraph._laplacian** (csgraph's ``laplacian``, which gcs-planner never calls) imports
  ``scipy.sparse.linalg`` and with it ``scipy.linalg``, which import numpy.testing themselves: without
  this deferral the first one saves little. It gets a stand-in in ``sys.modules`` (``_stand_in``) whose
  ``laplacian`` is a forwarder that loads the real module from its own file on its first call (and puts
  the real function in csgraph's place); any other attribute loads it at once.

Measured together they save 10-13 % of ``plan missions/fig6.geojson`` (each alone: 6-11 % and 1-10 %);
scipy.special's package and pyproj's extras, deferred once as well, were worth 3-7 % each and are
imported as usual. Only the console entry point (``cli.run``) does this, never an import of the library;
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


def _package_dir(name: str) -> Path | None:
    """Where the top-level package ``name`` is, found without importing it (None when it is not there)."""
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return None
    return Path(spec.origin).parent if spec is not None and spec.origin else None


def _stand_in(name: str, origin: Path | None, forward: tuple[str, ...]) -> bool:
    """Put a stand-in for module ``name`` (its file ``origin``) into sys.modules until its first use; True
    when registered.

    ``forward``: names the module's importers read when they are imported; each is a function that loads
    the real module on its first call and calls the real one (which then replaces the forwarder in the
    parent package, where it stood). Any other attribute loads the module and returns its own; dunder
    names (the import system's probes) raise AttributeError."""
    if name in sys.modules or origin is None or not origin.is_file():
        return False
    stand_in = types.ModuleType(name, f"Stand-in for {name} until its first use (gcs_planner.cli.startup).")
    real: list[types.ModuleType] = []
    forwarders: dict[str, object] = {}

    def load() -> types.ModuleType:
        if not real:
            spec = importlib.util.spec_from_file_location(name, origin)
            module = importlib.util.module_from_spec(spec)
            sys.modules[name] = module
            try:
                spec.loader.exec_module(module)
            except BaseException:
                sys.modules[name] = stand_in
                raise
            real.append(module)
            parent_name, _, child = name.rpartition(".")
            parent = sys.modules.get(parent_name) if parent_name else None
            if parent is not None:  # the package's names now the real ones
                setattr(parent, child, module)
                for n, f in forwarders.items():
                    if getattr(parent, n, None) is f:
                        setattr(parent, n, getattr(module, n))
        return real[0]

    def forwarder(n: str):
        def call(*args, **kwargs):
            return getattr(load(), n)(*args, **kwargs)

        call.__name__ = call.__qualname__ = n
        return call

    for n in forward:
        forwarders[n] = forwarder(n)
        setattr(stand_in, n, forwarders[n])

    def other(attr: str):  # PEP 562: every name the stand-in does not hold
        if attr.startswith("__"):
            raise AttributeError(attr)
        return getattr(load(), attr)

    stand_in.__getattr__ = other
    sys.modules[name] = stand_in
    return True


def defer_csgraph_laplacian() -> bool:
    """The stand-in for scipy.sparse.csgraph._laplacian (see the module docstring), unless
    scipy.sparse.csgraph is imported already; True when registered."""
    if not enabled() or "scipy.sparse.csgraph" in sys.modules:
        return False
    root = _package_dir("scipy")
    return _stand_in(LAPLACIAN, root and root / "sparse" / "csgraph" / "_laplacian.py", ("laplacian",))
