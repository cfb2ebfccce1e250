"""Reading a JSON file that a run wrote (kpis.json, run.json, a grid's run records)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def read_json(path: Path) -> Any:
    """The file's JSON; `ValueError` naming the file and the place for text that is not JSON
    (a half-written or hand-edited file), so the command's error line says which file."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None


__all__ = ["read_json"]
