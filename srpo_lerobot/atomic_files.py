"""Outputs written atomically (temp file + os.replace): a reader sees the old file or the new one,
never half of one, and an interrupted command leaves no torn result behind."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any


def write_atomically(path: Path, data: bytes) -> None:
    """Write `data` to `path` through a hidden temp file beside it, then rename it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_text_atomically(path: Path, text: str) -> None:
    write_atomically(path, text.encode())


def write_json_atomically(path: Path, payload: Any, **dumps_kwargs: Any) -> None:
    """JSON, indented for people to read (`dumps_kwargs` go to `json.dumps`, e.g. `default=str`)."""
    write_text_atomically(path, json.dumps(payload, **{"indent": 2, **dumps_kwargs}))
