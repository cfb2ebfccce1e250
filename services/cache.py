"""On-disk cache of derived arrays (network tables, routable parts, zones), keyed by a digest
of the inputs.

The cache lives in $RIDEPOOL_CACHE_DIR, else ~/.cache/ridepool. An entry is a folder
`<kind>-<key>/` of one `.npy` file per array; arrays are memory-mapped read-only when loaded
(`np.memmap`), so a large table costs memory only for the pages read, and processes reading the
same entry share them. A corrupt or partial entry is treated as missing and rebuilt.
"""

from __future__ import annotations

import hashlib
import json
import mmap
import os
import shutil
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

CACHE_FORMAT = 2
"""Bump when the meaning or layout of cached arrays changes, so old entries are not reused.
2: a folder of .npy files, memory-mapped (1: one .npz file, read into memory)."""
MMAP_MIN_BYTES = 1 << 16
"""Smaller arrays are read into memory (a mapping costs a page and a file handle)."""


def cache_dir() -> Path:
    root = os.environ.get("RIDEPOOL_CACHE_DIR")
    return Path(root) if root else Path.home() / ".cache" / "ridepool"


def digest(*, files: Iterable[Path] = (), params: dict[str, Any] | None = None) -> str:
    """A short hex key from the bytes of `files` and a JSON-able dict of parameters."""
    h = hashlib.sha256()
    h.update(f"format={CACHE_FORMAT}".encode())
    for path in files:
        h.update(str(Path(path).name).encode())
        with open(path, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    h.update(json.dumps(params or {}, sort_keys=True, default=str).encode())
    return h.hexdigest()[:20]


def entry_path(kind: str, key: str) -> Path:
    return cache_dir() / f"{kind}-{key}"


def load_arrays(kind: str, key: str) -> dict[str, np.ndarray] | None:
    """The arrays of an entry (large ones memory-mapped, read-only), None if absent or corrupt."""
    path = entry_path(kind, key)
    if not path.is_dir():
        return None
    out: dict[str, np.ndarray] = {}
    try:
        for file in sorted(path.glob("*.npy")):
            big = file.stat().st_size >= MMAP_MIN_BYTES
            array = np.load(file, mmap_mode="r" if big else None, allow_pickle=False)
            raw_map = getattr(array, "_mmap", None) if big else None
            if isinstance(raw_map, mmap.mmap):
                # lookups are scattered: no readahead, no mapping of neighbouring pages
                raw_map.madvise(mmap.MADV_RANDOM)
            out[file.stem] = array
    except (OSError, ValueError):
        return None
    return out or None


def _drop_cached_pages(fh: Any) -> None:
    """Write the file out and drop its pages from the page cache.

    The pages a write leaves in the cache are large folios, and a memory-mapped read maps a whole
    folio: a few scattered lookups would then count most of a table as resident. Read back
    through the MADV_RANDOM mapping of `load_arrays`, the file comes in page by page.
    """
    fh.flush()
    os.fsync(fh.fileno())
    if hasattr(os, "posix_fadvise"):
        os.posix_fadvise(fh.fileno(), 0, 0, os.POSIX_FADV_DONTNEED)


def save_arrays(kind: str, key: str, arrays: dict[str, np.ndarray]) -> Path:
    """Write atomically (temp folder + rename), so a killed build never leaves a partial entry."""
    folder = cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    path = entry_path(kind, key)
    tmp = Path(tempfile.mkdtemp(dir=folder, suffix=".tmp"))
    try:
        for name, array in arrays.items():
            with open(tmp / f"{name}.npy", "wb") as fh:
                np.save(fh, np.asarray(array), allow_pickle=False)
                if fh.tell() >= MMAP_MIN_BYTES:
                    _drop_cached_pages(fh)
        try:
            os.replace(tmp, path)
        except OSError:  # another process wrote the same entry first: keep theirs
            if not path.is_dir():
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return path
