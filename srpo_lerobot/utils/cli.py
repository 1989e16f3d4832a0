"""What every srpo-* command sets up before it parses its flags."""

from __future__ import annotations

import logging
import signal

DEFAULT_LOG_FORMAT = "%(levelname)s %(name)s: %(message)s"


def configure_logging(fmt: str = DEFAULT_LOG_FORMAT) -> None:
    """Show INFO logs on stderr.

    `force=True` because importing LeRobot already gave the root logger a WARNING-level handler
    (a module-level `logging.debug` call in `lerobot.utils.import_utils`), which turns a plain
    `basicConfig` into a no-op and silently hides every INFO line, such as srpo-viz's URL.
    """
    logging.basicConfig(level=logging.INFO, format=fmt, force=True)


def stop_on_sigterm() -> None:
    """`kill PID` (or a scheduler's SIGTERM) stops the command like Ctrl-C, so `finally` blocks run:
    temp files are removed, sim workers closed and partial outputs left resumable."""
    signal.signal(signal.SIGTERM, signal.default_int_handler)


class CommandError(SystemExit):
    """Exit with `code` after one line on stderr; `str()` is that line, so a caller running the
    command in its own process (srpo-retrain) can quote it."""

    def __init__(self, line: str, code: int = 2):
        super().__init__(code)
        self.line = line

    def __str__(self) -> str:
        return self.line


def fail(line: str, code: int = 2) -> None:
    """Print `line` to stderr and exit with `code` (2: bad input; 1: a fault; 130: interrupted)."""
    import sys

    print(line, file=sys.stderr)
    raise CommandError(line, code)
