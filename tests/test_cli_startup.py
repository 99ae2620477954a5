"""cli/startup.py: numpy's rarely used subpackages are loaded lazily in the command line's process, and
still work the moment they are used. Each case runs in a fresh interpreter (the effect is process-wide)."""

from __future__ import annotations

import os
import subprocess
import sys

from .conftest import ROOT

PROBE = """
import sys
from gcs_planner.cli.startup import defer_numpy_subpackages
made = defer_numpy_subpackages()
import scipy.sparse.csgraph  # what made every plan import them
executed = sorted(m for m in ("numpy.f2py.crackfortran", "numpy.ma.core", "numpy.testing._private.utils",
                              "numpy.polynomial.polynomial") if m in sys.modules)
print("made", ",".join(made))
print("executed", ",".join(executed))
import numpy as np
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


def test_numpy_subpackages_load_on_first_use_not_with_scipy():
    out = _probe({"GCS_PLANNER_LAZY_NUMPY": "1"})
    assert out["made"].split(",") == ["numpy.f2py", "numpy.testing", "numpy.ma", "numpy.polynomial"]
    assert out["executed"] == ""  # scipy's import no longer ran them
    assert out.get("used") == "ok"  # and each works the moment it is used


def test_switched_off_numpy_is_left_alone():
    out = _probe({"GCS_PLANNER_LAZY_NUMPY": "0"})
    assert out["made"] == "" and out["executed"]  # scipy imports them as before
    assert out.get("used") == "ok"  # and each works the moment it is used


def test_the_console_entry_point_defers_them():
    code = ("import sys\nimport gcs_planner.cli as c\nimport gcs_planner.cli.startup as s\n"
            "orig = s.defer_numpy_subpackages\n"
            "s.defer_numpy_subpackages = lambda: print('deferred', orig()) or []\n"
            "sys.argv = ['gcs-planner', '--version']\nc.run()\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0 and r.stdout.startswith("deferred ['numpy.f2py'"), (r.stdout, r.stderr)
