"""User-facing errors.

Anything a user can get wrong (a config value, a file, a depth image, a checkpoint, a CLI
argument) raises `UserError`. Entry points (`run_guarded`) turn it into one line on stderr and
a non-zero exit. Nothing else reaches the terminal as a traceback either: the machine's own
failures (a full disk, memory) and anything unexpected print one line, and the traceback goes
to a log file that the line names (`$DEFONET_LOG_DIR`, else `<temp dir>/defonet-logs`), where
a bug report can pick it up.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

T = TypeVar("T")

#: Exit code for user errors (argparse uses 2 as well).
USER_ERROR_EXIT = 2
#: Exit code for everything else (the machine's failures, bugs).
FAILURE_EXIT = 1


class UserError(Exception):
    """A problem the user can fix; its message names the culprit in one line."""


class ConfigError(UserError):
    """An invalid configuration value."""


class DataError(UserError):
    """A missing, corrupt or mismatched dataset."""


def one_line(message: object) -> str:
    return " ".join(str(message).split())


def crash_log_dir() -> Path:
    return Path(os.environ.get("DEFONET_LOG_DIR") or Path(tempfile.gettempdir()) / "defonet-logs")


def write_crash_log(program: str, exc: BaseException) -> Path | None:
    """The traceback of `exc` in a fresh log file; None if even that cannot be written."""
    stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
    path = crash_log_dir() / f"{program}-{stamp}-{os.getpid()}.log"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        text = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
        path.write_text(f"{program} {' '.join(sys.argv)}\n{text}")
    except OSError:
        return None
    return path


def _failure_line(program: str, exc: BaseException) -> str:
    log = write_crash_log(program, exc)
    where = f" (traceback in {log})" if log else ""
    if isinstance(exc, MemoryError):
        return f"{program}: error: out of memory{where}"
    if isinstance(exc, OSError):
        # The machine's failure (disk full, permissions, a vanished file): say which and where.
        name = exc.filename if exc.filename is not None else ""
        reason = exc.strerror or one_line(exc) or type(exc).__name__
        return f"{program}: error: {reason}{f': {name}' if name else ''}{where}"
    detail = one_line(exc)
    return (f"{program}: internal error: {type(exc).__name__}{f': {detail}' if detail else ''}"
            f" — please report it{where}")


def run_guarded(main: Callable[[], T], program: str = "defonet") -> T:
    """Run `main`; every failure becomes one line on stderr and a non-zero exit: a user error
    `program: error: <what and which>` (exit 2), anything else one line naming a log file that
    holds the traceback (exit 1)."""
    try:
        return main()
    except UserError as exc:
        print(f"{program}: error: {one_line(exc)}", file=sys.stderr)
        raise SystemExit(USER_ERROR_EXIT) from None
    except KeyboardInterrupt:
        print(f"{program}: interrupted", file=sys.stderr)
        raise SystemExit(130) from None
    except Exception as exc:  # noqa: BLE001 - the top level: nothing escapes as a traceback
        print(one_line(_failure_line(program, exc)), file=sys.stderr)
        raise SystemExit(FAILURE_EXIT) from None
