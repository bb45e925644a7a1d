"""Reference magnitudes: gravity (WGS84 normal gravity) and the geomagnetic field (WMM)."""

from __future__ import annotations

import datetime as dt
import importlib
import logging
import math
from dataclasses import dataclass
from typing import Any

from pygeomag import GeoMag, decimal_year_from_date

from icocal.calibration.errors import InvalidArgumentError, ReferenceUnavailableError

log = logging.getLogger(__name__)

# WGS84 constants, NIMA TR8350.2 (3rd ed., 2000), tables 3.1-3.3 and eq. 4-1.
WGS84_A = 6378137.0  # semi-major axis, m
WGS84_F = 1.0 / 298.257223563  # flattening
WGS84_GAMMA_E = 9.7803253359  # normal gravity at the equator, m/s^2
WGS84_K = 0.00193185265241  # Somigliana constant k = (b gamma_p) / (a gamma_e) - 1
WGS84_E2 = 0.00669437999013  # first eccentricity squared
WGS84_M = 0.00344978650684  # omega^2 a^2 b / GM


def normal_gravity(latitude_deg: float, height_m: float = 0.0) -> float:
    """Normal gravity in m/s^2 at geodetic latitude and ellipsoidal height.

    Somigliana's closed formula on the ellipsoid (TR8350.2 eq. 4-1), then the
    second-order free-air correction above it (TR8350.2 eq. 4-3):
    gamma_h = gamma (1 - 2/a (1 + f + m - 2 f sin^2 phi) h + 3 h^2 / a^2),
    about -3.086e-6 m/s^2 per metre near the surface. Valid for heights of a
    few tens of km; no terrain or local anomaly (those reach 1e-3 m/s^2).
    """
    if not (math.isfinite(latitude_deg) and -90.0 <= latitude_deg <= 90.0):
        raise InvalidArgumentError(f"latitude must be within -90..90 degrees, got {latitude_deg}")
    if not (math.isfinite(height_m) and -12000.0 <= height_m <= 100000.0):
        raise InvalidArgumentError(f"height must be within -12 km..100 km, got {height_m} m")
    s2 = math.sin(math.radians(latitude_deg)) ** 2
    gamma = WGS84_GAMMA_E * (1.0 + WGS84_K * s2) / math.sqrt(1.0 - WGS84_E2 * s2)
    h = height_m
    factor = 1.0 - 2.0 / WGS84_A * (1.0 + WGS84_F + WGS84_M - 2.0 * WGS84_F * s2) * h
    return gamma * (factor + 3.0 * h * h / WGS84_A**2)


# pygeomag's WMM coefficient modules (in-memory data, no file reads) by validity span.
_WMM_MODULES = (
    (2025.0, 2030.0, "pygeomag.wmm.wmm_2025", "WMM_2025"),
    (2020.0, 2025.0, "pygeomag.wmm.wmm_2020", "WMM_2020"),
    (2015.0, 2020.0, "pygeomag.wmm.wmm_2015v2", "WMM_2015v2"),
)


@dataclass(frozen=True, slots=True)
class EarthField:
    """The main geomagnetic field at a place and date, from the World Magnetic Model.

    north, east and down are the field's components in uT (WMM's X, Y, Z); total is
    its intensity F. outside_validity names the model used past its five-year span.
    """

    north_ut: float
    east_ut: float
    down_ut: float
    model: str
    outside_validity: str | None = None

    @property
    def total_ut(self) -> float:
        return math.sqrt(self.north_ut**2 + self.east_ut**2 + self.down_ut**2)

    @property
    def horizontal_ut(self) -> float:
        return math.hypot(self.north_ut, self.east_ut)


def _coefficients_for(year: float) -> tuple[Any, str, str | None]:
    """The WMM coefficients for a decimal year, their name, and a warning past validity.

    Past the newest model's span the newest model is used all the same: the secular
    variation keeps it usable for a while (a few hundred nT per year of drift), and a
    bench must not stop calibrating because a package update is late.
    """
    for first, last, module, name in _WMM_MODULES:
        if first <= year < last:
            return getattr(importlib.import_module(module), name), name, None
    first, last, module, name = _WMM_MODULES[0]
    if year >= last:
        warning = (
            f"{year:.2f} is past {name}'s validity ({first:.0f}-{last:.0f}); using it all the "
            "same: update pygeomag for a newer World Magnetic Model"
        )
        return getattr(importlib.import_module(module), name), name, warning
    raise ReferenceUnavailableError(
        f"no World Magnetic Model covers {year:.2f} (pygeomag ships 2015.0-2030.0); "
        "give the field magnitude in uT instead"
    )


def earth_field(
    latitude_deg: float, longitude_deg: float, height_m: float, date: dt.date
) -> EarthField:
    """The main geomagnetic field (WMM) at latitude, longitude, height and date."""
    if not (math.isfinite(latitude_deg) and -90.0 <= latitude_deg <= 90.0):
        raise InvalidArgumentError(f"latitude must be within -90..90 degrees, got {latitude_deg}")
    if not (math.isfinite(longitude_deg) and -180.0 <= longitude_deg <= 180.0):
        raise InvalidArgumentError(
            f"longitude must be within -180..180 degrees, got {longitude_deg}"
        )
    # WMM altitude range is -1 km .. 850 km (pygeomag GeoMag.calculate docstring).
    if not (math.isfinite(height_m) and -1000.0 <= height_m <= 850000.0):
        raise InvalidArgumentError(f"height must be within -1 km..850 km, got {height_m} m")
    year = float(decimal_year_from_date(date))
    coefficients, name, warning = _coefficients_for(year)
    if warning is not None:
        log.warning("%s", warning)
    try:
        result = GeoMag(coefficients_data=coefficients).calculate(
            glat=latitude_deg,
            glon=longitude_deg,
            alt=height_m / 1000.0,
            time=year,
            allow_date_outside_lifespan=warning is not None,
        )
    except Exception as exc:
        raise ReferenceUnavailableError(f"World Magnetic Model evaluation failed: {exc}") from exc
    field = EarthField(
        float(result.x) / 1e3, float(result.y) / 1e3, float(result.z) / 1e3, name, warning
    )
    if not (math.isfinite(field.total_ut) and field.total_ut > 0):
        raise ReferenceUnavailableError(f"World Magnetic Model returned {field.total_ut} uT")
    return field


def earth_field_magnitude_ut(
    latitude_deg: float, longitude_deg: float, height_m: float, date: dt.date
) -> float:
    """Total intensity of the main geomagnetic field in uT from the World Magnetic Model."""
    return earth_field(latitude_deg, longitude_deg, height_m, date).total_ut
