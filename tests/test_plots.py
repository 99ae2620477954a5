"""Pictures are produced for every mission, have a sensible size and are not blank."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib import image

from gcs_planner.cli import main

from .conftest import MISSIONS


def _check_png(path, min_w=600, min_h=300):
    img = image.imread(str(path))
    h, w = img.shape[:2]
    assert w >= min_w and h >= min_h, (path, w, h)
    rgb = img[..., :3]
    assert rgb.std() > 0.02, f"{path} looks blank"
    # a real drawing uses many colours (paths, obstacles, threats), not only background and axes
    assert len(np.unique((rgb.reshape(-1, 3) * 16).astype(int), axis=0)) > 12


@pytest.mark.parametrize("path", MISSIONS, ids=[p.stem for p in MISSIONS])
def test_plan_and_simulate_pictures(path, tmp_path):
    out = tmp_path / path.stem
    assert main(["plan", str(path), "--out", str(out), "-q", "--kml"]) == 0
    _check_png(out / "map.png")
    _check_png(out / "timeline.png")
    assert main(["simulate", str(out), "-q"]) == 0
    _check_png(out / "flight.png")
    kml = (out / "fleet.kml").read_text()
    assert kml.count("<LineString>") == len(list(out.glob("*.plan")))
    assert 'xmlns="http://www.opengis.net/kml/2.2"' in kml


def test_no_plots_option(tmp_path):
    out = tmp_path / "np"
    assert main(["plan", str(MISSIONS[0]), "--out", str(out), "-q", "--no-plots"]) == 0
    assert not (out / "map.png").exists() and not (out / "timeline.png").exists()
