"""Local metric frame around a scenario: lon/lat <-> planar metres (x east, y north).

An azimuthal equidistant projection centred on the scenario keeps distances from the centre
exact and distances between points within 50 km of it within a few parts per million of the
WGS84 geodesic. Headings are converted at the point itself, so meridian convergence is
accounted for. Longitudes are unwrapped before the centre is taken, so scenarios that straddle
the antimeridian work.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pyproj import Geod, Transformer

GEOD = Geod(ellps="WGS84")
_STEP_M = 1.0  # baseline for heading conversion


def wrap_lon(lon: np.ndarray | float) -> np.ndarray | float:
    """Longitude into [-180, 180)."""
    return (np.asarray(lon) + 180.0) % 360.0 - 180.0


@dataclass(frozen=True, slots=True)
class LocalFrame:
    """Azimuthal equidistant frame centred at (lon0_deg, lat0_deg)."""

    lon0_deg: float
    lat0_deg: float
    _fwd: Transformer = field(init=False, repr=False, compare=False)
    _inv: Transformer = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        crs = f"+proj=aeqd +lat_0={self.lat0_deg!r} +lon_0={self.lon0_deg!r} +datum=WGS84 +units=m +no_defs"
        object.__setattr__(self, "_fwd", Transformer.from_crs("EPSG:4326", crs, always_xy=True))
        object.__setattr__(self, "_inv", Transformer.from_crs(crs, "EPSG:4326", always_xy=True))

    @classmethod
    def around(cls, lonlats: np.ndarray) -> LocalFrame:
        """Frame centred on the middle of a set of (lon, lat) points (antimeridian-safe)."""
        ll = np.asarray(lonlats, dtype=float).reshape(-1, 2)
        lon = np.degrees(np.unwrap(np.radians(ll[:, 0])))
        lon0 = 0.5 * (lon.min() + lon.max())
        lat0 = 0.5 * (ll[:, 1].min() + ll[:, 1].max())
        return cls(float(wrap_lon(lon0)), float(lat0))

    def to_xy(self, lon: np.ndarray | float, lat: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Project lon/lat (degrees) to local x east, y north (metres)."""
        x, y = self._fwd.transform(np.asarray(lon, dtype=float), np.asarray(lat, dtype=float))
        return np.asarray(x), np.asarray(y)

    def to_lonlat(self, x: np.ndarray | float, y: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Local metres back to lon/lat (degrees, lon in [-180, 180))."""
        lon, lat = self._inv.transform(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        return np.asarray(wrap_lon(lon)), np.asarray(lat)

    def points_xy(self, lonlat: np.ndarray) -> np.ndarray:
        """(N, 2) lon/lat -> (N, 2) x/y."""
        a = np.asarray(lonlat, dtype=float).reshape(-1, 2)
        x, y = self.to_xy(a[:, 0], a[:, 1])
        return np.column_stack([x, y])

    def heading_to_angle(self, lon: np.ndarray | float, lat: np.ndarray | float,
                         heading_deg: np.ndarray | float) -> np.ndarray:
        """True heading (deg, clockwise from north) at a point -> local angle (rad, CCW from +x)."""
        lon, lat, hdg = np.broadcast_arrays(np.asarray(lon, float), np.asarray(lat, float),
                                            np.asarray(heading_deg, float))
        lon2, lat2, _ = GEOD.fwd(lon, lat, hdg, np.full(lon.shape, _STEP_M))
        x1, y1 = self.to_xy(lon, lat)
        x2, y2 = self.to_xy(lon2, lat2)
        return np.arctan2(y2 - y1, x2 - x1)

    def angle_to_heading(self, x: np.ndarray | float, y: np.ndarray | float,
                         angle_rad: np.ndarray | float) -> np.ndarray:
        """Local angle (rad, CCW from +x) at a local point -> true heading (deg in [0, 360))."""
        x, y, a = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float), np.asarray(angle_rad, float))
        lon1, lat1 = self.to_lonlat(x, y)
        lon2, lat2 = self.to_lonlat(x + _STEP_M * np.cos(a), y + _STEP_M * np.sin(a))
        az, _, _ = GEOD.inv(lon1, lat1, lon2, lat2)
        return np.asarray(az) % 360.0


def densify_lonlat(ring: np.ndarray, step_deg: float = 0.002) -> np.ndarray:
    """Sample the edges of a lon/lat ring (RFC 7946: edges straight in lon/lat) the short way round."""
    ring = np.asarray(ring, dtype=float)
    out = []
    for (x0, y0), (x1, y1) in zip(ring[:-1], ring[1:]):
        dx = (x1 - x0 + 180.0) % 360.0 - 180.0
        n = max(1, math.ceil(max(abs(dx), abs(y1 - y0)) / step_deg))
        k = np.arange(n) / n
        out.append(np.column_stack([x0 + dx * k, y0 + (y1 - y0) * k]))
    out.append(ring[-1:])
    pts = np.vstack(out)
    pts[:, 0] = wrap_lon(pts[:, 0])
    return pts


def geodesic_distance(lon1, lat1, lon2, lat2) -> np.ndarray:
    """WGS84 geodesic distance in metres."""
    _, _, d = GEOD.inv(lon1, lat1, lon2, lat2)
    return np.asarray(d)


STD_T0 = 288.15
STD_LAPSE = 0.0065


ISA_T0_K = 288.15
ISA_LAPSE_K_PER_M = 0.0065


def density_ratio(alt_amsl_m: float | np.ndarray, temp_c: float | np.ndarray | None = None) -> float | np.ndarray:
    """Density ratio rho/rho0 at an altitude above mean sea level: ISA pressure, and the ISA temperature
    unless ``temp_c`` (the air temperature at that altitude) is given: rho/rho0 = (p/p0)(T0/T)."""
    h = np.asarray(alt_amsl_m, dtype=float)
    if temp_c is None:
        return (1.0 - 2.25577e-5 * h) ** 4.25588
    return (1.0 - 2.25577e-5 * h) ** 5.25588 * ISA_T0_K / (np.asarray(temp_c, dtype=float) + 273.15)


ISA_P0_PA = 101325.0
# g / (R L) of the standard atmosphere's troposphere: p/p_ref = (T/T_ref) ** this along a 6.5 K/km lapse
PRESSURE_EXPONENT = 5.25588


@dataclass(frozen=True, slots=True, kw_only=True)
class Atmosphere:
    """Air for EAS <-> TAS. The temperature is ``home_temp_c`` at ``home_alt_amsl_m`` falling 6.5 K/km above it,
    or the ISA temperature when ``home_temp_c`` is None. The pressure is ``home_pressure_hpa`` at home (a
    barometer's reading on the airfield) falling along that lapse, or ISA's when it is None. The density ratio
    is (p/p0)(T0/T): what a pitot's dynamic pressure makes of true airspeed."""

    home_alt_amsl_m: float = 0.0
    home_temp_c: float | None = None
    home_pressure_hpa: float | None = None

    def temp_c(self, alt_amsl_m):
        if self.home_temp_c is None:
            return ISA_T0_K - ISA_LAPSE_K_PER_M * alt_amsl_m - 273.15
        return self.home_temp_c - ISA_LAPSE_K_PER_M * (alt_amsl_m - self.home_alt_amsl_m)

    def density_ratio(self, alt_amsl_m):
        if self.home_pressure_hpa is None:
            if self.home_temp_c is None:
                return density_ratio(alt_amsl_m)
            return density_ratio(alt_amsl_m, self.temp_c(np.asarray(alt_amsl_m, float)))
        h = np.asarray(alt_amsl_m, float)
        t_home = float(self.temp_c(self.home_alt_amsl_m)) + 273.15
        t = np.asarray(self.temp_c(h), float) + 273.15
        p = self.home_pressure_hpa * 100.0 * (t / t_home) ** PRESSURE_EXPONENT
        return p / ISA_P0_PA * ISA_T0_K / t

    def describe(self) -> str:
        p = "standard pressure" if self.home_pressure_hpa is None else f"{self.home_pressure_hpa:.2f} hPa"
        t = "the standard temperature" if self.home_temp_c is None else f"{self.home_temp_c:g} °C"
        return f"{p} and {t} at home ({self.home_alt_amsl_m:g} m above mean sea level), 6.5 K/km above it"

    def tas_to_eas(self, tas: float, alt_amsl_m: float) -> float:
        return float(tas * math.sqrt(float(self.density_ratio(alt_amsl_m))))

    def eas_to_tas(self, eas: float, alt_amsl_m: float) -> float:
        return float(eas / math.sqrt(float(self.density_ratio(alt_amsl_m))))


def tas_to_eas(tas: float, alt_amsl_m: float) -> float:
    """Equivalent airspeed that gives true airspeed ``tas`` at ``alt_amsl_m`` (no wind)."""
    return float(tas * math.sqrt(float(density_ratio(alt_amsl_m))))


def eas_to_tas(eas: float, alt_amsl_m: float) -> float:
    """True airspeed for an equivalent airspeed at ``alt_amsl_m``."""
    return float(eas / math.sqrt(float(density_ratio(alt_amsl_m))))
