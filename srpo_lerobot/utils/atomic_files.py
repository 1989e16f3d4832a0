"""The project's one atomic writer: every output (file or folder) is written under a hidden temp
name beside its destination, then renamed into place, so a reader sees the old output or the new
one, never half of one, and an interrupted command leaves no torn result behind."""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


@contextmanager
def atomic_path(path: Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temp path beside `path`; on a clean exit it replaces `path`, on an error it is removed.

    `suffix` is the temp name's ending (default: `path`'s own, since writers such as PyAV, numpy
    and matplotlib choose the format from it). A folder may be written there too (it replaces an
    existing empty or absent destination).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ending = path.suffix if suffix is None else suffix
    tmp = path.with_name(f".{path.stem}.tmp{ending}")
    _remove(tmp)
    try:
        yield tmp
        if tmp.is_dir() and path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)  # os.replace renames a folder over an empty one only
        os.replace(tmp, path)
    finally:
        _remove(tmp)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def write_atomically(path: Path, data: bytes) -> None:
    """Write `data` to `path` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text_atomically(path: Path, text: str) -> None:
    write_atomically(path, text.encode())


def write_json_atomically(path: Path, payload: Any, **dumps_kwargs: Any) -> None:
    """JSON, indented for people to read (`dumps_kwargs` go to `json.dumps`, e.g. `default=str`)."""
    write_text_atomically(path, json.dumps(payload, **{"indent": 2, **dumps_kwargs}))
