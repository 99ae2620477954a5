"""What the command line does before anything else: imports that every start paid for and no command uses
are deferred to their first use.

* **numpy's rarely used subpackages.** scipy 1.17's array-API layer (``scipy._lib.array_api_compat.numpy``,
  imported with ``scipy.sparse``) copies every attribute of numpy, and numpy imports a subpackage the
  first time its attribute is read: so every ``plan`` imported numpy.f2py, numpy.testing, numpy.ma and
  numpy.polynomial, about 0.13 s of a 1.3 s command on fig6, without using any of them.
  ``defer_numpy_subpackages`` puts each of them in place as a module that the standard library's
  ``importlib.util.LazyLoader`` executes on its first attribute access: copying the module object does
  not load it, using it does.
* **Modules that other imports pull in for a function gcs-planner never calls.** Each gets a stand-in in
  ``sys.modules`` (``_stand_in``): the names its importers read at import time are forwarders that load
  the real module from its own file on their first call (and put the real function in the parent
  package's place); any other attribute loads it at once. Measured here, per plan:

  - ``scipy.sparse.csgraph._laplacian`` (csgraph's ``laplacian``), which imports ``scipy.sparse.linalg``
    and with it ``scipy.linalg``: 0.06-0.1 s.
  - ``scipy.special``'s package: network/clothoid.py uses one function of it, ``fresnel``, a ufunc of
    the compiled ``scipy.special._ufuncs``; the package's ``__init__`` also builds scipy's array-API
    wrappers of every special function: 0.06-0.07 s, against 0.012 s for the compiled module alone.
    The stand-in gives ``fresnel`` from ``_ufuncs`` (scipy.special's own object: its ``fresnel`` is that
    ufunc).
  - ``pyproj._show_versions`` (``importlib.metadata``), ``pyproj.sync`` (grid downloads:
    ``urllib.request``, ``http.client``, ``ssl``, ``email``) and ``certifi`` (pyproj.network imports it
    and asks it for its CA bundle only when no CA bundle is set in the environment): 0.03-0.04 s of
    pyproj's 0.08-0.1 s.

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
PYPROJ_STAND_INS = (("pyproj._show_versions", ("show_versions",)),  # module, the names pyproj imports of it
                    ("pyproj.sync", ("_download_resource_file",)))


def enabled() -> bool:
    """Deferring is on unless GCS_PLANNER_LAZY_IMPORTS (or GCS_PLANNER_LAZY_NUMPY) is "0"."""
    return all(os.environ.get(name, "1") != "0" for name in (ENV_SWITCH, OLD_ENV_SWITCH))


def defer_unused_imports() -> list[str]:
    """Everything this module defers (see its docstring); returns the modules now deferred."""
    return (defer_numpy_subpackages() + ([LAPLACIAN] if defer_csgraph_laplacian() else [])
            + ([SPECIAL] if defer_scipy_special() else []) + defer_pyproj_extras())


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


def _stand_in(name: str, origin: Path | None, *, package: bool = False, forward: tuple[str, ...] = (),
              cheap: dict | None = None) -> bool:
    """Put a stand-in for module ``name`` (its file ``origin``, a package's ``__init__.py`` when
    ``package``) into sys.modules until its first use; True when registered.

    ``forward``: names the module's importers read when they are imported; each is a function that loads
    the real module on its first call and calls the real one (which then replaces the forwarder in the
    parent package, where it stood). ``cheap``: names served without loading the module, each by a
    function that returns the object. Any other attribute loads the module and returns its own; dunder
    names (the import system's probes) raise AttributeError. A package's submodules import as usual
    beneath the stand-in; the package's ``__init__`` then finds them loaded."""
    if name in sys.modules or origin is None or not origin.is_file():
        return False

    def spec_of():
        return importlib.util.spec_from_file_location(
            name, origin, submodule_search_locations=[str(origin.parent)] if package else None)

    stand_in = types.ModuleType(name, f"Stand-in for {name} until its first use (gcs_planner.cli.startup).")
    if package:
        stand_in.__path__ = [str(origin.parent)]
        stand_in.__spec__, stand_in.__file__, stand_in.__package__ = spec_of(), str(origin), name
    real: list[types.ModuleType] = []
    forwarders: dict[str, object] = {}

    def load() -> types.ModuleType:
        if not real:
            spec = spec_of()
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
        if cheap and attr in cheap and not real:
            return cheap[attr]()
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
    return _stand_in(LAPLACIAN, root and root / "sparse" / "csgraph" / "_laplacian.py", forward=("laplacian",))


def defer_scipy_special() -> bool:
    """The stand-in for the scipy.special package (see the module docstring); True when registered."""
    if not enabled():
        return False
    root = _package_dir("scipy")
    cheap = {n: (lambda n=n: getattr(importlib.import_module(SPECIAL + "._ufuncs"), n)) for n in SPECIAL_FROM_UFUNCS}
    return _stand_in(SPECIAL, root and root / "special" / "__init__.py", package=True, cheap=cheap)


def defer_pyproj_extras() -> list[str]:
    """The stand-ins for pyproj's show_versions and grid-download modules and for certifi (see the module
    docstring), unless pyproj is imported already; returns the modules now deferred."""
    if not enabled() or "pyproj" in sys.modules:
        return []
    root = _package_dir("pyproj")
    made = [name for name, names in PYPROJ_STAND_INS
            if _stand_in(name, root and root / (name.rpartition(".")[2] + ".py"), forward=names)]
    certifi = _package_dir("certifi")
    if _stand_in("certifi", certifi and certifi / "__init__.py", package=True):
        made.append("certifi")
    return made
