"""The sites file: which radar a SAC/SIC is, where it stands and how noisy it is.

Layout (YAML; every key but sac, sic optional where CAT034 I120 gives the position)::

    defaults:                       # for every radar below and for radars only CAT034 names
      range_sigma_m: 50.0
      azimuth_sigma_deg: 0.06
      scan_period_s: 4.0            # used until the data show the radar's own
      position_tolerance_m: 200.0   # CAT034 I120 farther than this from the file: warning
      height_tolerance_m: 100.0
    sites:
      - sac: 20
        sic: 129
        radar_id: BCN               # [A-Za-z0-9_]+; default S<sac>_<sic>
        name: Barcelona             # free text
        latitude_deg: 41.30070233
        longitude_deg: 2.1020582
        height_m: 27.257            # antenna height above the WGS-84 ellipsoid
        range_sigma_m: 30.0
        azimuth_sigma_deg: 0.04
        scan_period_s: 4.0
        reports_altitude: true      # false for a primary-only radar

A radar seen in the data but not in the file becomes a site when CAT034 I120 gives its
position (named ``S<sac>_<sic>``, with the defaults' noise); a radar with no position at
all has no site, and its records are rejected (``unknown_radar``). Where both the file and
I120 give a position, the file's is used and the difference is reported
(``SiteTable.check_position``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import yaml

from radar_bias.io.asterix.errors import SitesError
from radar_bias.model.types import RADAR_ID_RE, RadarSite

DEFAULTS = {"range_sigma_m": 50.0, "azimuth_sigma_deg": 0.06, "scan_period_s": 4.0,
            "position_tolerance_m": 200.0, "height_tolerance_m": 100.0}
_SITE_KEYS = {"sac", "sic", "radar_id", "name", "latitude_deg", "longitude_deg", "height_m",
              "range_sigma_m", "azimuth_sigma_deg", "azimuth_sigma_rad", "scan_period_s",
              "reports_altitude"}
EARTH_RADIUS_M = 6371008.8


def default_radar_id(sac: int, sic: int) -> str:
    return f"S{int(sac)}_{int(sic)}"


@dataclass
class SiteEntry:
    """One radar of the sites file (position None until known)."""

    sac: int
    sic: int
    radar_id: str
    name: str = ""
    latitude_deg: float | None = None
    longitude_deg: float | None = None
    height_m: float = 0.0
    range_sigma_m: float = DEFAULTS["range_sigma_m"]
    azimuth_sigma_rad: float = math.radians(DEFAULTS["azimuth_sigma_deg"])
    scan_period_s: float = DEFAULTS["scan_period_s"]
    reports_altitude: bool = True
    from_file: bool = True
    position_source: str = "sites file"
    i120_distance_m: float | None = None       # file vs CAT034 I120, horizontal
    scan_period_given: bool = False            # else the defaults' until the data show it

    @property
    def has_position(self) -> bool:
        return self.latitude_deg is not None and self.longitude_deg is not None

    def site(self) -> RadarSite:
        return RadarSite(radar_id=self.radar_id, latitude_deg=float(self.latitude_deg),
                         longitude_deg=float(self.longitude_deg), height_m=float(self.height_m),
                         range_sigma_m=float(self.range_sigma_m),
                         azimuth_sigma_rad=float(self.azimuth_sigma_rad),
                         scan_period_s=float(self.scan_period_s),
                         reports_altitude=bool(self.reports_altitude))


def ground_distance_m(lat1, lon1, lat2, lon2) -> float:
    """Great-circle distance on a sphere (enough to compare two statements of a position)."""
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dp, dl = p2 - p1, math.radians(lon2 - lon1)
    a = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * EARTH_RADIUS_M * math.asin(min(1.0, math.sqrt(a)))


@dataclass
class SiteTable:
    """SAC/SIC -> SiteEntry, from a sites file and what CAT034 says (module docstring)."""

    entries: dict = field(default_factory=dict)          # (sac, sic) -> SiteEntry
    defaults: dict = field(default_factory=lambda: dict(DEFAULTS))
    warnings: list = field(default_factory=list)

    @classmethod
    def load(cls, path) -> "SiteTable":
        try:
            doc = yaml.safe_load(Path(path).read_text()) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise SitesError(f"{path}: {exc}") from None
        return cls.from_dict(doc, str(path))

    @classmethod
    def from_dict(cls, doc: dict, where: str = "sites") -> "SiteTable":
        if not isinstance(doc, dict):
            raise SitesError(f"{where}: expected a mapping with 'sites' (and 'defaults')")
        unknown = set(doc) - {"sites", "defaults"}
        if unknown:
            raise SitesError(f"{where}: unknown keys {sorted(unknown)}")
        defaults = dict(DEFAULTS)
        for k, v in (doc.get("defaults") or {}).items():
            if k not in DEFAULTS:
                raise SitesError(f"{where}: defaults: unknown key {k!r} (allowed: {sorted(DEFAULTS)})")
            defaults[k] = float(v)
        table = cls(defaults=defaults)
        ids = set()
        for i, s in enumerate(doc.get("sites") or []):
            here = f"{where}: sites[{i}]"
            if not isinstance(s, dict) or "sac" not in s or "sic" not in s:
                raise SitesError(f"{here}: needs sac and sic")
            bad = set(s) - _SITE_KEYS
            if bad:
                raise SitesError(f"{here}: unknown keys {sorted(bad)} (allowed: {sorted(_SITE_KEYS)})")
            sac, sic = int(s["sac"]), int(s["sic"])
            if not (0 <= sac <= 255 and 0 <= sic <= 255):
                raise SitesError(f"{here}: sac and sic are 0..255")
            rid = str(s.get("radar_id", default_radar_id(sac, sic)))
            if not RADAR_ID_RE.match(rid):
                raise SitesError(f"{here}: radar_id {rid!r} must match [A-Za-z0-9_]+")
            if rid in ids or (sac, sic) in table.entries:
                raise SitesError(f"{here}: radar {rid} / SAC {sac} SIC {sic} given twice")
            ids.add(rid)
            az = s.get("azimuth_sigma_rad")
            az = math.radians(float(s.get("azimuth_sigma_deg", defaults["azimuth_sigma_deg"]))) if az is None else float(az)
            lat, lon = s.get("latitude_deg"), s.get("longitude_deg")
            if (lat is None) != (lon is None):
                raise SitesError(f"{here}: give both latitude_deg and longitude_deg, or neither")
            e = SiteEntry(sac=sac, sic=sic, radar_id=rid, name=str(s.get("name", "")),
                          latitude_deg=None if lat is None else float(lat),
                          longitude_deg=None if lon is None else float(lon),
                          height_m=float(s.get("height_m", 0.0)),
                          range_sigma_m=float(s.get("range_sigma_m", defaults["range_sigma_m"])),
                          azimuth_sigma_rad=az,
                          scan_period_s=float(s.get("scan_period_s", defaults["scan_period_s"])),
                          reports_altitude=bool(s.get("reports_altitude", True)),
                          scan_period_given="scan_period_s" in s)
            if e.has_position:
                try:
                    e.site()
                except ValueError as exc:
                    raise SitesError(f"{here}: {exc}") from None
            table.entries[(sac, sic)] = e
        return table

    def entry(self, sac: int, sic: int) -> SiteEntry | None:
        return self.entries.get((int(sac), int(sic)))

    def known(self, sac: int, sic: int) -> bool:
        e = self.entry(sac, sic)
        return e is not None and e.has_position

    def sites(self) -> list:
        """RadarSite of every radar with a position, in (sac, sic) order."""
        return [e.site() for _, e in sorted(self.entries.items()) if e.has_position]

    def check_position(self, sac, sic, height_m, latitude_deg, longitude_deg) -> str | None:
        """Take a CAT034 I120 position: a radar not in the file gets a site from it; for one
        in the file, the difference is checked. Returns a warning (or None)."""
        key = (int(sac), int(sic))
        e = self.entries.get(key)
        if e is None or not e.has_position:
            if e is None:
                e = SiteEntry(sac=key[0], sic=key[1], radar_id=default_radar_id(*key),
                              range_sigma_m=self.defaults["range_sigma_m"],
                              azimuth_sigma_rad=math.radians(self.defaults["azimuth_sigma_deg"]),
                              scan_period_s=self.defaults["scan_period_s"], from_file=False)
            self.entries[key] = replace(e, latitude_deg=float(latitude_deg), longitude_deg=float(longitude_deg),
                                        height_m=float(height_m), position_source="CAT034 I120")
            return None
        if e.position_source == "CAT034 I120":
            return None
        d = ground_distance_m(e.latitude_deg, e.longitude_deg, latitude_deg, longitude_deg)
        dh = abs(float(height_m) - e.height_m)
        msg = None
        if d > self.defaults["position_tolerance_m"] or dh > self.defaults["height_tolerance_m"]:
            msg = (f"radar {e.radar_id} (SAC {key[0]} SIC {key[1]}): CAT034 I120 position is "
                   f"{d:.0f} m horizontally and {dh:.0f} m in height from the sites file's; "
                   f"the file's is used")
            if msg not in self.warnings:
                self.warnings.append(msg)
        e.position_source = "sites file, checked against CAT034 I120"
        e.i120_distance_m = d
        return msg

    def set_scan_period(self, sac, sic, period_s: float) -> None:
        e = self.entries.get((int(sac), int(sic)))
        if e is not None and period_s > 0:
            self.entries[(int(sac), int(sic))] = replace(e, scan_period_s=float(period_s))
