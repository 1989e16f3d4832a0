"""An exclusive, non-blocking lock on a file, released when its holder exits or dies (kill -9
included), for outputs that two runs must not write at once."""

from __future__ import annotations

import fcntl
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def exclusive_lock(path: Path, busy: str) -> Iterator[None]:
    """Hold `path` locked for the block, or raise BlockingIOError("`busy` (held by ...)") naming
    the other holder's pid and command. `path` may be deleted while held (e.g. with its folder);
    when its folder holds nothing else at the end, both are removed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        handle = path.open("a+")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "another process"
            handle.close()
            raise BlockingIOError(f"{busy} (held by {holder})") from None
        try:  # the previous holder may have deleted the file after we opened it: lock the new one
            same = os.stat(path).st_ino == os.fstat(handle.fileno()).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        handle.close()
    handle.truncate(0)
    handle.write(f"pid {os.getpid()}: {' '.join(sys.argv)}")
    handle.flush()
    try:
        yield
    finally:
        try:  # a folder made only to hold the lock goes with it (still locked: no other holder)
            if [p.name for p in path.parent.iterdir()] == [path.name]:
                path.unlink()
                path.parent.rmdir()
        except OSError:
            pass
        handle.close()
