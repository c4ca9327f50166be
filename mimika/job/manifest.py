"""Per-unit manifests: what a unit read and wrote, so that a rerun redoes only what is stale.

A manifest is ``<output>/<unit>/manifest.json``, rewritten atomically after every finished
output::

    {"format": "mimika-manifest/1", "mimika": "0.1.0", "unit": "Jaw_head",
     "inputs": {"take": {"path": "...", "sha256": "..."}, "layout": {...}, "mesh": {...}, ...},
     "inputs_sha256": "...",          # over the input hashes
     "plan_key": "...",               # inputs + every setting of the unit + mimika version
     "complete": true,                # every planned output was written
     "outputs": {"Jaw_head/frames/Jaw.0001.png": {"kind": "frame", "key": "...",
                 "size": 1234, "sha256": "..."}, ...},
     "summary": {...}}                # what the report shows (no timings: reruns are identical)

An output is *fresh* when its entry's ``key`` (the hash of the inputs and of the settings that
output depends on) matches the new plan, the file exists, and its size and sha256 match the
entry.  Anything else is redone.  Nothing here deletes a file the manifest does not list.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import shutil
from pathlib import Path

from mimika import __version__
from mimika._atomic import atomic_open
from mimika.engine._readonly import ReadOnlyDict, read_only

__all__ = [
    "MANIFEST_NAME",
    "FORMAT",
    "sha256_file",
    "read_manifest",
    "Manifest",
    "is_fresh",
    "remove_stale_temporaries",
    "TEMP_FILE",
]

MANIFEST_NAME = "manifest.json"
FORMAT = "mimika-manifest/1"
#: Temporary names made by :mod:`mimika._atomic` (``.NAME.XXXX.tmpSUFFIX``) and by the USDZ
#: writer's scratch folder (``.NAME.XXXX.usdz.d``).
TEMP_FILE = re.compile(r"^\..+\.[^.]*tmp[^/]*$|^\..+\.usdz\.d$")


def sha256_file(path: str | os.PathLike, *, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


def read_manifest(path: str | os.PathLike) -> dict | None:
    """The manifest at ``path``, or None when it is missing, unreadable or of another format
    (a unit without a usable manifest is redone from scratch)."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return None
    if not isinstance(data, dict) or data.get("format") != FORMAT or not isinstance(data.get("outputs"), dict):
        return None
    return data


def is_fresh(root: Path, rel: str, entry: dict | None, key: str) -> bool:
    """True when the output ``root/rel`` recorded as ``entry`` needs no redoing for ``key``."""
    if not entry or entry.get("key") != key:
        return False
    p = root / rel
    try:
        if not p.is_file() or p.stat().st_size != entry.get("size"):
            return False
    except OSError:
        return False
    return sha256_file(p) == entry.get("sha256")


class Manifest:
    """The manifest of one unit being (re)done; :meth:`add` records an output and saves.

    Parameters
    ----------
    root : Path
        The job's output folder; output paths are relative to it (POSIX separators).
    unit : str
        The unit's name; the manifest lives at ``root/unit/manifest.json``.
    inputs : dict
        ``{"take": {"path": str, "sha256": str}, ...}``.
    plan_key : str
        Hash of the inputs and all of the unit's settings.
    """

    def __init__(self, root: Path, unit: str, inputs: dict, plan_key: str):
        self.root = Path(root)
        self.unit = unit
        self.path = self.root / unit / MANIFEST_NAME
        self.old = read_manifest(self.path) or {"outputs": {}}
        self.data = {
            "format": FORMAT,
            "mimika": __version__,
            "unit": unit,
            "inputs": inputs,
            "inputs_sha256": hashlib.sha256(json.dumps(inputs, sort_keys=True).encode()).hexdigest(),
            "plan_key": plan_key,
            "complete": False,
            "outputs": {},
            "summary": {},
        }
        self._entry_text: dict[str, tuple[dict, str]] = {}  # rel -> (entry, its JSON line)

    def old_entry(self, rel: str) -> dict | None:
        return self.old["outputs"].get(rel)

    def fresh(self, rel: str, key: str) -> bool:
        """Whether ``rel`` was written before for this ``key`` and is intact; if so it is kept."""
        entry = self.old_entry(rel)
        if is_fresh(self.root, rel, entry, key):
            self.data["outputs"][rel] = read_only(entry)
            return True
        return False

    def add(self, rel: str, kind: str, key: str, *, save: bool = True) -> dict:
        """Record the finished output ``rel`` (size, sha256 read from disk) and save."""
        p = self.root / rel
        entry = read_only({"kind": kind, "key": key, "size": p.stat().st_size, "sha256": sha256_file(p)})
        self.data["outputs"][rel] = entry
        if save:
            self.save()
        return entry

    def drop_unplanned(self, planned: set[str]) -> list[str]:
        """Delete the files the old manifest lists that the new plan no longer makes (a frame
        range that shrank, a format that changed); returns their relative paths."""
        gone = []
        for rel in sorted(set(self.old["outputs"]) - planned):
            p = self.root / rel
            if p.is_file() and not p.is_symlink():
                with contextlib.suppress(OSError):
                    p.unlink()
                gone.append(rel)
        return gone

    def finish(self, summary: dict) -> None:
        """Mark the unit complete with its report ``summary`` and save."""
        self.data["summary"] = summary
        self.data["complete"] = True
        self.save()

    def save(self) -> None:
        """Write the manifest: ``json.dump(doc, indent=1)`` with the outputs sorted, byte for byte.
        It is saved after every output (each frame of a render), so each entry's JSON is kept
        from the save that first wrote it: a save costs a join over the entries, not an
        encoding of them all (which made a unit's saves grow with the square of its frames).
        Entries are read-only (an edit in place, which the kept text would miss, raises
        ``TypeError``): a changed entry is a new one, and is encoded when it is saved."""
        outputs = self.data["outputs"]
        cache = self._entry_text
        parts = []
        for rel, entry in sorted(outputs.items()):
            if not isinstance(entry, ReadOnlyDict):  # put there by hand: frozen from now on
                entry = outputs[rel] = read_only(entry)
            c = cache.get(rel)
            if c is None or c[0] is not entry:  # new or replaced: encoded
                c = cache[rel] = (entry, f"  {json.dumps(rel)}: {_json_at(entry, 2)}")
            parts.append(c[1])
        for rel in [r for r in cache if r not in outputs]:
            del cache[rel]
        body = ",\n".join(
            f" {json.dumps(k)}: " + (("{\n" + ",\n".join(parts) + "\n }" if parts else "{}") if k == "outputs" else _json_at(v, 1))
            for k, v in self.data.items())
        text = "{\n" + body + "\n}\n"
        with atomic_open(self.path, "w", encoding="utf-8") as fh:
            fh.write(text)


def _json_at(value, level: int) -> str:
    """``value`` as ``json.dump(..., indent=1)`` writes it ``level`` deep in a document: the same
    text with every line after the first indented ``level`` more (JSON strings hold no newline)."""
    text = json.dumps(value, indent=1, sort_keys=False, allow_nan=False)
    return text.replace("\n", "\n" + " " * level) if level else text


def remove_stale_temporaries(root: str | os.PathLike) -> list[Path]:
    """Remove temporary files (and USDZ scratch folders) that a killed run left under ``root``.

    Only names of the form that :mod:`mimika._atomic` makes (``.NAME.XXXX.tmpSUFFIX``) and the
    USDZ writer's ``.NAME.XXXX.usdz.d`` folders are touched; symlinks are never followed.
    Returns what was removed.
    """
    root = Path(root)
    removed: list[Path] = []
    if not root.is_dir():
        return removed
    for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
        for d in list(dirnames):
            if TEMP_FILE.match(d) and d.endswith(".usdz.d"):
                p = Path(dirpath) / d
                if not p.is_symlink():
                    shutil.rmtree(p, ignore_errors=True)
                    removed.append(p)
                dirnames.remove(d)
        for f in filenames:
            if TEMP_FILE.match(f) and ".tmp" in f:
                p = Path(dirpath) / f
                with contextlib.suppress(OSError):
                    p.unlink()
                    removed.append(p)
    return sorted(removed)
