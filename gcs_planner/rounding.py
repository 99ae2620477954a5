"""Rounding many numbers at once, to exactly the floats Python's ``round`` gives.

The output files carry every path point rounded (paths.geojson, mission.html): on a 24-aircraft
plan that was 200,000 calls of ``round(float(v), n)``, about 0.1-0.2 s of the command.
"""

from __future__ import annotations

import numpy as np


def rounded(values, ndigits: int) -> list:
    """``values`` (any array shape) as nested lists of ``round(float(v), ndigits)``, bit for bit.

    Python's round takes the value's exact binary expansion to ``ndigits`` decimals (half to even) and
    returns the double nearest to that decimal. Here ``rint(v * 10**n) / 10**n`` does the same: the
    division of an integer-valued double by an exact power of ten is the double nearest to the decimal,
    and ``rint`` picks the same integer unless the product's own rounding error could have carried it
    across a half. Those few values (within a few units in the last place of a half, and any too
    large for the product to hold its integer part exactly) are rounded by Python's round itself."""
    if not 0 <= ndigits <= 15:
        raise ValueError(f"ndigits {ndigits} outside 0..15")
    a = np.asarray(values, dtype=float)
    scale = 10.0 ** ndigits  # exact for these ndigits
    with np.errstate(invalid="ignore", over="ignore"):  # inf and NaN go to Python's round below
        v = a * scale
        out = np.rint(v) / scale
        mag = np.abs(v)
        frac = mag - np.floor(mag)
        doubtful = ~(np.abs(frac - 0.5) > 8 * np.spacing(mag)) | ~(mag < 2.0 ** 50)  # NaN and inf included
    for i in np.flatnonzero(doubtful.ravel()):
        out.flat[i] = round(float(a.flat[i]), ndigits)
    return out.tolist()
