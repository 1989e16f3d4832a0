"""Worker processes that die with their parent, so a `kill -9` of a command leaves no orphans
(srpo-record's sim workers and srpo-eval / srpo-online's sim pool).

A worker blocked in a pipe write or in MuJoCo never notices its parent is gone on its own. On Linux
the kernel kills it (`prctl(PR_SET_PDEATHSIG, SIGKILL)`); elsewhere, and as a second line where the
parent died before the prctl call, a daemon thread polls the parent's pid.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading

PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>
WATCH_INTERVAL_S = 0.5


def exit_with_parent(parent_pid: int) -> None:
    """Make this process exit when `parent_pid` (the process that started it) exits.

    Call it first thing in the worker. PR_SET_PDEATHSIG fires when the parent's *thread* that
    started the worker ends, so start workers from a thread that outlives them (the main thread).
    """
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass  # no prctl: the watchdog below still works
    if os.getppid() != parent_pid:  # the parent died before we got here
        os._exit(1)
    threading.Thread(target=_watch, args=(parent_pid,), name="parent-watchdog", daemon=True).start()


def _watch(parent_pid: int) -> None:
    # The worker is re-parented (to init or a subreaper) once its parent dies.
    while os.getppid() == parent_pid:
        threading.Event().wait(WATCH_INTERVAL_S)
    os._exit(1)
