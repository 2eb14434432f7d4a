"""Files under the data dir, named by content: ``<kind>/<sha[:2]>/<sha256>.<ext>``, written atomically.

A write goes to a temp file in the target folder and is moved into place with ``os.replace``, so a
reader never sees half a file and a crash leaves at most a stray ``.tmp``. Writing the same content
twice is a no-op. No database, no web framework: bytes and paths only.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import time
from pathlib import Path

KINDS = {"image": "", "preview": ".jpg", "mask": ".png", "confidence": ".png", "probs": ".npz", "video": "",
         "superpixels": ".png", "work": ".png", "ortho": ".tif"}
"""Stored kinds and their default extension (``work``: an upload's decoded pixels, ``app.maps.images``; ``ortho``:
an orthomosaic's Cloud-Optimized GeoTIFFs, named ``<media sha>_<what>``, ``app.services.orthomosaics``)."""


class Storage:
    """Content-addressed file store rooted at ``root`` (``<data_dir>/files``)."""

    def __init__(self, root: Path):
        self.root = Path(root)

    def path(self, kind: str, name: str, ext: str = "") -> Path:
        """Where a file of ``kind`` named ``name`` (a sha256, optionally suffixed) lives."""
        if kind not in KINDS:
            raise ValueError(f"unknown storage kind {kind!r}")
        if not name or any(c in name for c in "/\\.") or len(name) < 2:
            raise ValueError(f"bad storage name {name!r}")
        return self.root / kind / name[:2] / f"{name}{ext or KINDS[kind]}"

    def put(self, kind: str, data: bytes, ext: str = "", name: str | None = None) -> str:
        """Store ``data``; returns its name (its sha256 unless ``name`` is given)."""
        name = name or hashlib.sha256(data).hexdigest()
        target = self.path(kind, name, ext)
        if target.is_file() and target.stat().st_size == len(data):
            return name
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=".", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, target)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return name

    def temp_file(self, kind: str) -> Path:
        """A new empty temp file in ``kind``'s folder (``.*.tmp``: swept by :meth:`sweep_temp` if left behind), to
        write a large file in place and :meth:`adopt` it."""
        folder = self.root / kind
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".", suffix=".tmp")
        os.close(fd)
        return Path(tmp)

    def adopt(self, tmp: Path, kind: str, name: str, ext: str = "") -> Path:
        """Move the finished file ``tmp`` (same file system) into place as ``name`` (atomic); returns its path."""
        target = self.path(kind, name, ext)
        target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp, target)
        return target

    def read(self, kind: str, name: str, ext: str = "") -> bytes:
        return self.path(kind, name, ext).read_bytes()

    def sweep_temp(self, older_than_s: float = 0.0) -> int:
        """Delete temp files a killed process left behind (``.*.tmp`` beside their target) whose last write is at
        least ``older_than_s`` ago (younger ones may belong to another live process); returns the count."""
        cutoff = time.time() - older_than_s
        stale = 0
        for p in self.root.rglob(".*.tmp") if self.root.exists() else ():
            try:
                if p.stat().st_mtime <= cutoff:
                    p.unlink()
                    stale += 1
            except FileNotFoundError:  # its writer just moved it into place
                pass
        return stale

    def files(self) -> list[Path]:
        """Every stored file (tests and maintenance)."""
        return sorted(p for p in self.root.rglob("*") if p.is_file()) if self.root.exists() else []
