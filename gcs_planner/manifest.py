"""``manifest.json``: the list of files one `plan` run wrote, so that `upload`, `verify` and `simulate`
use exactly that set.

A directory written by `plan` is one consistent set (it is built beside the target and swapped in
whole). The manifest names every file of the set with its size and SHA-256, and which mission files
belong to which vehicle. A mission file in the directory that the manifest does not list (copied in
from another plan, left by hand) is refused by name; so is a listed one that is missing. A listed file
whose content changed since `plan` wrote it is refused by `upload` (it was never verified) unless the
operator says ``--allow-changed``, and reported by `verify` and `simulate`, which check what is there.

Directories without a manifest (written by gcs-planner before 0.5, or by hand) are used as they are,
with a warning.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

from .errors import InvalidInputError

MANIFEST = "manifest.json"
FORMAT = "gcs-planner manifest"
MISSION_SUFFIXES = (".plan", ".waypoints")
# besides the mission files, what upload/verify/simulate/fly read; a missing picture is no problem
USED = ("scenario.geojson", "summary.json", "paths.geojson")
UNLISTED = (MANIFEST, "timings.json")  # timings differ from run to run; the manifest must not


class ManifestError(InvalidInputError):
    """A planned directory's files do not match its manifest; the message names every file."""


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def write_manifest(d: Path, vehicles: list[str]) -> dict:
    """Write DIR/manifest.json listing every file now in ``d`` (written last, by `plan`)."""
    files = {p.name: {"bytes": p.stat().st_size, "sha256": _digest(p)}
             for p in sorted(d.iterdir()) if p.is_file() and p.name not in UNLISTED}
    doc = {"format": FORMAT, "version": 1,
           "vehicles": {vid: [n for n in (f"{vid}.plan", f"{vid}.waypoints") if n in files] for vid in vehicles},
           "files": files}
    (d / MANIFEST).write_text(json.dumps(doc, indent=1) + "\n")
    return doc


@dataclass(frozen=True)
class DirCheck:
    """What a directory holds against its manifest (``manifest`` None: there is none)."""

    manifest: dict | None
    unlisted: tuple[str, ...] = ()   # mission files the manifest does not list
    missing: tuple[str, ...] = ()    # listed files that are gone
    changed: tuple[str, ...] = ()    # listed files whose content differs
    vehicles: tuple[str, ...] = field(default=())

    def problems(self, *, refuse_changed: tuple[str, ...] = ()) -> list[str]:
        """What is wrong; a changed file counts only when it is one of ``refuse_changed``."""
        out = []
        changed = [n for n in self.changed if n in refuse_changed]
        if self.unlisted:
            out.append(f"not written by this plan (not in {MANIFEST}): {', '.join(self.unlisted)}")
        if self.missing:
            out.append(f"listed in {MANIFEST} but missing: {', '.join(self.missing)}")
        if changed:
            out.append(f"changed since `plan` wrote {'it' if len(changed) == 1 else 'them'} "
                       f"(SHA-256 differs from {MANIFEST}): {', '.join(changed)}")
        return out


def check_dir(d: Path) -> DirCheck:
    """Compare the directory with its manifest; raises ManifestError when the manifest is unreadable."""
    mp = d / MANIFEST
    if not mp.exists():
        return DirCheck(None)
    try:
        doc = json.loads(mp.read_text())
        if doc.get("format") != FORMAT or not isinstance(doc.get("files"), dict) \
                or not isinstance(doc.get("vehicles"), dict):
            raise ValueError("not a gcs-planner manifest")
    except ValueError as e:
        raise ManifestError(f"{mp}: unreadable ({e}); re-plan the directory") from None
    files: dict = doc["files"]
    unlisted = sorted(p.name for p in d.iterdir()
                      if p.is_file() and p.suffix in MISSION_SUFFIXES and p.name not in files)
    missing, changed = [], []
    for name, rec in files.items():
        p = d / name
        if not p.is_file():
            if p.suffix in MISSION_SUFFIXES or name in USED:
                missing.append(name)
        elif p.stat().st_size != rec.get("bytes") or _digest(p) != rec.get("sha256"):
            changed.append(name)
    return DirCheck(doc, tuple(unlisted), tuple(sorted(missing)), tuple(sorted(changed)),
                    tuple(doc["vehicles"]))


def require_vehicles(check: DirCheck, vehicles: list[str], d: Path) -> None:
    """Refuse vehicles the manifest does not plan (a stale vehicle's mission)."""
    if check.manifest is None:
        return
    extra = [v for v in vehicles if v not in check.vehicles]
    if extra:
        raise ManifestError(f"{d}: {', '.join(extra)} {'is' if len(extra) == 1 else 'are'} not in this plan "
                            f"({MANIFEST} lists {', '.join(check.vehicles) or 'no vehicle'})")


def checked_dir(d: Path, command: str, *, vehicles: list[str] | None = None,
                refuse_changed: tuple[str, ...] = (), warn=None) -> DirCheck:
    """The check `upload`, `verify`, `simulate` and `fly` make before they use DIR.

    Raises ManifestError (exit 2) naming every unlisted or missing file, and every changed one among
    ``refuse_changed`` (the files `upload` sends); ``warn(text)`` gets what is only worth a warning."""
    check = check_dir(d)
    if check.manifest is None:
        if warn is not None and any(p.suffix in MISSION_SUFFIXES for p in d.iterdir()):
            warn(f"{d}: no {MANIFEST}, so {command} cannot tell whether these files are one plan "
                 "(re-plan with this version to get one)")
        return check
    probs = check.problems(refuse_changed=refuse_changed)
    if probs:
        refused = set(check.changed) & set(refuse_changed)
        raise ManifestError(f"{d}: {command} refuses the directory: " + "; ".join(probs)
                            + ("" if not refused else
                               " (re-plan, or give --allow-changed to upload edited files anyway)")
                            + ("" if not check.unlisted else " (remove them or re-plan)"))
    if check.changed and warn is not None:
        warn(f"{d}: changed since `plan` wrote them: {', '.join(check.changed)}")
    if vehicles is not None:
        require_vehicles(check, vehicles, d)
    return check
