"""The MAVLink endpoint's failsafe bounds as data: ``link/data/failsafes/<name>.toml`` (``lab``, the default, and
``open-sim``) or a user's file, each number ``{ value, source }`` (:class:`twisttilt.files.TableReader`).

:func:`read_failsafes` returns the keyword arguments of :class:`twisttilt.link.mavlink.EndpointConfig` (SI: m, rad,
s) and the provenance of each; this module needs neither pymavlink nor a socket, so a file is checked before
anything listens.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from twisttilt.errors import InputError
from twisttilt.files import TableReader, builtin_names, read_toml, resolve

PACKAGE, FOLDER = "twisttilt.link", "data/failsafes"
DEFAULT_FAILSAFES = "lab"


@dataclass(frozen=True, slots=True)
class FailsafeFile:
    """A failsafe file read: its name, path, the :class:`~twisttilt.link.mavlink.EndpointConfig` keyword
    arguments (m, rad, s, a fraction) and each number's source by dotted key."""

    name: str
    path: Path
    limits: dict
    provenance: dict

    def as_dict(self) -> dict:
        return {"name": self.name, "path": str(self.path), "limits": dict(self.limits),
                "provenance": dict(self.provenance)}


def failsafe_names() -> list[str]:
    """Return the built-in failsafe files' names."""
    return builtin_names(PACKAGE, folder=FOLDER)


def read_failsafes(name_or_path: str | Path = DEFAULT_FAILSAFES) -> FailsafeFile:
    """Return the failsafe file ``name_or_path`` (a built-in name or a ``.toml`` path) read and checked.

    Raises :class:`~twisttilt.errors.InputError` naming the file and the key on anything missing, unknown or out
    of range.
    """
    path = resolve(name_or_path, package=PACKAGE, kind="failsafe", error=InputError, folder=FOLDER)
    doc = read_toml(path, kind="failsafe", error=InputError)
    r = TableReader(path, error=InputError)
    r.only(doc, {"schema", "name", "description", "pose", "link", "fence", "joints", "battery", "landing",
                 "params"}, "")
    if doc.get("schema") != 1:
        raise r.fail("schema", f"expected 1, got {doc.get('schema')!r}")
    name = r.string(doc, "name", "")
    sections = {
        "pose": {"stale_s", "lost_s"}, "link": {"lost_s"},
        "fence": {"xy_m", "z_m", "tilt_deg", "breach_margin_m"},
        "joints": {"homed_deg", "fault_deg", "fault_s"}, "battery": {"min_fraction", "low_s"},
        "landing": {"landed_z_m", "landed_v_m_s", "landed_hold_s"}, "params": {"range_factor"},
    }
    t = {}
    for sec, keys in sections.items():
        t[sec] = r.table(doc, sec, "")
        r.only(t[sec], keys, f"{sec}.")

    def num(sec: str, key: str, unit: str, **kw) -> float:
        return r.number(t[sec], key, f"{sec}.", unit=unit, **kw)

    z_lo, z_hi = r.number(t["fence"], "z_m", "fence.", size=2, lo=0.0, unit="m")
    if not z_lo < z_hi:
        raise r.fail("fence.z_m", f"expected [low, high] with low < high, got [{z_lo}, {z_hi}]")
    limits = {
        "stale_pose_s": num("pose", "stale_s", "s", lo=0.0, lo_open=True, hi=10.0),
        "pose_lost_s": num("pose", "lost_s", "s", lo=0.0, hi=60.0),
        "link_lost_s": num("link", "lost_s", "s", lo=0.0, lo_open=True, hi=600.0),
        "fence_xy_m": num("fence", "xy_m", "m", lo=0.0, lo_open=True, hi=100.0),
        "fence_z_m": (z_lo, z_hi),
        "fence_tilt_rad": math.radians(num("fence", "tilt_deg", "degrees", lo=0.0, hi=90.0)),
        "breach_margin_m": num("fence", "breach_margin_m", "m", lo=0.0, hi=100.0),
        "homed_rad": math.radians(num("joints", "homed_deg", "degrees", lo=0.0, lo_open=True, hi=180.0)),
        "joint_fault_rad": math.radians(num("joints", "fault_deg", "degrees", lo=0.0, lo_open=True, hi=180.0)),
        "joint_fault_s": num("joints", "fault_s", "s", lo=0.0, lo_open=True, hi=60.0),
        "min_supply_fraction": num("battery", "min_fraction", "of the supply's span", lo=0.0, hi=1.0),
        "low_supply_s": num("battery", "low_s", "s", lo=0.0, hi=60.0),
        "landed_z_m": num("landing", "landed_z_m", "m", lo=0.0, lo_open=True, hi=1.0),
        "landed_v_m_s": num("landing", "landed_v_m_s", "m/s", lo=0.0, lo_open=True, hi=10.0),
        "landed_hold_s": num("landing", "landed_hold_s", "s", lo=0.0, hi=60.0),
        "param_range_factor": num("params", "range_factor", "× the starting gain", lo=1.0, hi=1e6),
    }
    return FailsafeFile(name, path, limits, dict(r.provenance))
