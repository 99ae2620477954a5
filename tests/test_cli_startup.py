"""cli/startup.py: numpy's rarely used subpackages and scipy.sparse.linalg (through csgraph's laplacian)
are loaded lazily in the command line's process, and still work the moment they are used; these tests
fail when a new numpy or scipy stops that from working. Each case runs in a fresh interpreter (the
effect is process-wide)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from .conftest import ROOT

PROBE = """
import sys
for name in [m for m in sys.modules if m == "certifi" or m.startswith("certifi.")]:
    del sys.modules[name]  # a site hook may import it at start-up (this machine's does); most do not
from gcs_planner.cli.startup import defer_unused_imports
made = defer_unused_imports()
import scipy.sparse.csgraph  # what made every plan import them
import gcs_planner.network.clothoid  # from scipy.special import fresnel
executed = sorted(m for m in ("numpy.f2py.crackfortran", "numpy.ma.core", "numpy.testing._private.utils",
                              "numpy.polynomial.polynomial", "scipy.sparse.linalg", "scipy.linalg")
                  if m in sys.modules)
print("made", ",".join(made))
print("executed", ",".join(executed))
import scipy.optimize
assert abs(scipy.optimize.brentq(lambda t: t * t - 2, 0, 2) - 2 ** 0.5) < 1e-9
import numpy as np
from scipy.sparse import csr_array
from scipy.sparse.csgraph import dijkstra, laplacian
assert dijkstra(csr_array([[0, 2.0], [0, 0]]), indices=0).tolist() == [0.0, 2.0]
g = np.array([[0, 1, 2], [1, 0, 0], [2, 0, 0]], float)
assert laplacian(g).tolist() == [[3, -1, -2], [-1, 1, 0], [-2, 0, 2]]
assert laplacian(csr_array(g), normed=True).toarray().round(6).tolist() == [
    [1, -0.57735, -0.816497], [-0.57735, 1, 0], [-0.816497, 0, 1]]
assert scipy.sparse.csgraph.laplacian.__module__ == "scipy.sparse.csgraph._laplacian"  # the real one now
from scipy.sparse.csgraph._laplacian import LinearOperator, laplacian as direct
assert direct is scipy.sparse.csgraph.laplacian and callable(LinearOperator)
assert int(np.ma.masked_array([1, 2, 3], mask=[0, 1, 0]).sum()) == 4
np.testing.assert_array_equal(np.arange(3), [0, 1, 2])
assert np.polynomial.Polynomial([1, 2])(3) == 7
from numpy.polynomial import chebyshev
assert chebyshev.chebval(1.0, [1, 1]) == 2
assert callable(np.f2py.run_main)
print("used ok")
"""


def _probe(env_extra: dict) -> dict:
    env = dict(os.environ, **env_extra)
    r = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, cwd=ROOT, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    return dict(line.split(" ", 1) if " " in line else (line, "") for line in r.stdout.splitlines())


def test_unused_imports_load_on_first_use_not_with_scipy():
    out = _probe({"GCS_PLANNER_LAZY_IMPORTS": "1", "GCS_PLANNER_LAZY_NUMPY": "1"})
    assert out["made"].split(",") == ["numpy.f2py", "numpy.testing", "numpy.ma", "numpy.polynomial",
                                      "scipy.sparse.csgraph._laplacian"]
    assert out["executed"] == ""  # scipy's import no longer ran them
    assert out.get("used") == "ok"  # and each works the moment it is used (laplacian: the real function's values)


@pytest.mark.parametrize("switch", ["GCS_PLANNER_LAZY_IMPORTS", "GCS_PLANNER_LAZY_NUMPY"])
def test_switched_off_imports_are_left_alone(switch):
    out = _probe({"GCS_PLANNER_LAZY_IMPORTS": "1", "GCS_PLANNER_LAZY_NUMPY": "1", switch: "0"})
    assert out["made"] == ""
    assert {"numpy.f2py.crackfortran", "scipy.sparse.linalg"} <= set(out["executed"].split(","))  # as before
    assert out.get("used") == "ok"


def test_the_console_entry_point_defers_them():
    code = ("import sys\nimport gcs_planner.cli as c\nimport gcs_planner.cli.startup as s\n"
            "orig = s.defer_unused_imports\n"
            "s.defer_unused_imports = lambda: print('deferred', orig()) or []\n"
            "sys.argv = ['gcs-planner', '--version']\nc.run()\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0 and r.stdout.startswith("deferred ['numpy.f2py'"), (r.stdout, r.stderr)


def test_a_plan_loads_neither_numpy_ma_nor_pymavlink(tmp_path):
    """np.unique without return_index imports numpy.ma (np.ma.is_masked: arrays.unique instead), and
    pymavlink's dialect is only needed to send or parse messages: a whole `plan` run, its check of the
    written files included, imports neither."""
    import subprocess
    import sys

    from .conftest import ROOT

    # as the console entry point starts (startup.py's deferrals first); numpy.ma's place in sys.modules is
    # a lazy module until its first use, its core module only once it is really loaded
    code = ("import sys, gcs_planner.cli.startup as s; s.defer_unused_imports(); import gcs_planner.cli as c; "
            "rc = c.main(['plan', sys.argv[1], '--out', sys.argv[2], '-q']); "
            "print('numpy.ma.core' in sys.modules, 'pymavlink.dialects.v20.common' in sys.modules); sys.exit(rc)")
    r = subprocess.run([sys.executable, "-c", code, str(ROOT / "missions" / "fig6.geojson"), str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "False False"


@pytest.mark.parametrize("sig,code,said", [("SIGINT", 130, "interrupted"), ("SIGTERM", 143, "terminated")])
def test_a_signal_during_the_start_up_ends_the_process_at_once(sig, code, said):
    """Until a command begins its work, SIGINT and SIGTERM end the process at once with their exit codes (an
    interrupt raised inside an import can come out as another error); a command's work then gets the orderly
    stop (KeyboardInterrupt / Terminated), and `fly` keeps the start-up's handling until its journal opens."""
    code_ = ("import os, signal, sys, time\n"
             "from gcs_planner import outcome\n"
             "outcome.exit_at_once_on_signals()\n"
             "assert outcome.exits_at_once_on_signals()\n"
             f"os.kill(os.getpid(), signal.{sig})\n"
             "time.sleep(5)\n"
             "print('not ended')\n")
    r = subprocess.run([sys.executable, "-c", code_], capture_output=True, text=True, timeout=60)
    assert (r.returncode, r.stdout, r.stderr) == (code, "", said + "\n")
    # the command's work: the orderly stop's exceptions; `fly` marked to end its start-up itself
    code_ = ("import signal, sys\n"
             "from gcs_planner import outcome\n"
             "from gcs_planner.cli import _dispatch, build_parser\n"
             "from gcs_planner.cli.fly import cmd_fly\n"
             "outcome.exit_at_once_on_signals()\n"
             "seen = []\n"
             "def fn(args, out):\n"
             "    seen.append(outcome.exits_at_once_on_signals())\n"
             f"    signal.raise_signal(signal.{sig})\n"
             "args = build_parser().parse_args(['validate', 'x.geojson'])\n"
             "args.fn = fn\n"
             "rc = _dispatch(args)\n"
             "print(seen, rc, cmd_fly.ends_start_up_itself)\n")
    r = subprocess.run([sys.executable, "-c", code_], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 0 and r.stdout.split() == ["[False]", str(code), "True"], (r.stdout, r.stderr)
    assert r.stderr == said + "\n"


def test_the_console_script_handles_signals_before_the_commands_load():
    """`gcs-planner` (pyproject's script) puts the start-up's signal handling in place before gcs_planner.cli
    (every command's module, about 0.1 s) loads: a Ctrl-C then ends it with 130, not a traceback."""
    import tomllib

    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["gcs-planner"] == "gcs_planner.console:run"
    code = ("import sys, importlib.abc\n"
            "from gcs_planner import outcome\n"
            "seen = []\n"
            "class Watch(importlib.abc.MetaPathFinder):\n"
            "    def find_spec(self, name, path, target=None):\n"
            "        if name == 'gcs_planner.cli':\n"
            "            seen.append(outcome.exits_at_once_on_signals())\n"
            "sys.meta_path.insert(0, Watch())\n"
            "import gcs_planner.console as c\n"
            "sys.argv = ['gcs-planner', '--version']\n"
            "try:\n"
            "    c.run()\n"
            "except SystemExit as e:\n"
            "    print(seen, e.code)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0 and r.stdout.split("\n")[-2] == "[True] 0", (r.stdout, r.stderr)
