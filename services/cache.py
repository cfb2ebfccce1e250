"""On-disk cache of derived arrays (network tables, zones), keyed by a digest of the inputs.

The cache lives in $RIDEPOOL_CACHE_DIR, else ~/.cache/ridepool. An entry is one uncompressed
.npz file (fast to load); a corrupt or partial entry is treated as missing and rebuilt.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

CACHE_FORMAT = 1
"""Bump when the meaning of a cached array changes, so old entries are not reused."""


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


def load_arrays(kind: str, key: str) -> dict[str, np.ndarray] | None:
    path = cache_dir() / f"{kind}-{key}.npz"
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            return {name: data[name] for name in data.files}
    except (OSError, ValueError, zipfile.BadZipFile):
        return None


def save_arrays(kind: str, key: str, arrays: dict[str, np.ndarray]) -> Path:
    """Write atomically (temp file + rename), so a killed build never leaves a partial entry."""
    folder = cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{kind}-{key}.npz"
    fd, tmp = tempfile.mkstemp(dir=folder, suffix=".npz.tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)  # type: ignore[arg-type]
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path
