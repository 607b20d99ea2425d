"""User-facing errors.

Anything a user can get wrong (a config value, a file, a depth image, a checkpoint, a CLI
argument) raises `UserError`. Entry points turn it into one line on stderr and a non-zero exit,
never a traceback; everything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")

#: Exit code for user errors (argparse uses 2 as well).
USER_ERROR_EXIT = 2


class UserError(Exception):
    """A problem the user can fix; its message names the culprit in one line."""


class ConfigError(UserError):
    """An invalid configuration value."""


class DataError(UserError):
    """A missing, corrupt or mismatched dataset."""


def one_line(message: object) -> str:
    return " ".join(str(message).split())


def run_guarded(main: Callable[[], T], program: str = "defonet") -> T:
    """Run `main`; on a user error print `program: error: <one line>` and exit non-zero."""
    try:
        return main()
    except UserError as exc:
        print(f"{program}: error: {one_line(exc)}", file=sys.stderr)
        raise SystemExit(USER_ERROR_EXIT) from None
    except KeyboardInterrupt:
        print(f"{program}: interrupted", file=sys.stderr)
        raise SystemExit(130) from None
