"""Files and folders that defonet writes: atomically, with the user's umask, and only its own.

One rule for every writer (docs/bad_inputs.md, "Output safety"):

- A file is written to a temporary sibling and renamed into place, so a reader or a crash never
  sees half of it; the file gets the permissions of an ordinary file (0666 minus the umask), not
  the 0600 of a temporary file, so a shared results folder stays readable to the team.
- A folder output (a dataset, an evaluation report) is built in a staging sibling and swapped
  into place. A command replaces or deletes only a folder it provably made: one holding the
  marker file `.defonet-output.json` (its kind and who wrote it), or a folder of that kind
  written before the marker existed (each kind says how it is recognised). Anything else is
  refused with one line naming the folder.
- Staging and retired siblings carry a random token as well as the pid
  (`<name>.partial-<pid>-<token>`), so their names cannot be a user's, and abandoned ones are
  cleaned only when they carry the marker and their writer no longer runs.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import secrets
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

from defonet.errors import UserError

MARKER = ".defonet-output.json"
STAGING = ".partial-"
RETIRED = ".old-"


# -- files ----------------------------------------------------------------------------------
def _file_mode() -> int:
    """0666 minus the process umask (reading the umask means setting it; put it straight back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def name_the_output(exc: OSError, path: Path) -> None:
    """An OSError from inside a library (zipfile, torch.save, a file object's write) often has no
    file name; give it the output being written, so the one-line error says where."""
    if exc.filename is None:
        exc.filename = str(path)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary sibling of `path` to write to (by any library that wants a file name); on a
    clean exit it gets ordinary file permissions and is renamed to `path`, on an error removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(handle)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, _file_mode())
        os.replace(tmp_path, path)
    except OSError as exc:
        name_the_output(exc, path)
        raise
    finally:
        tmp_path.unlink(missing_ok=True)


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    """Write `data` to `path` atomically (see `atomic_path`)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return path


def finite_or_none(value: float) -> float | None:
    """A float for strict JSON: NaN and ±inf become null (what each reader documents)."""
    return float(value) if math.isfinite(value) else None


def write_text_atomic(path: str | Path, text: str) -> Path:
    return write_bytes_atomic(path, text.encode())


# -- folders --------------------------------------------------------------------------------
def mark(folder: Path, kind: str) -> None:
    """Write the ownership marker into `folder`."""
    from defonet import __version__

    # No timestamp: the same inputs must give byte-identical output folders (and DVC hashes).
    record = {"kind": kind, "writer": f"defonet {__version__}"}
    write_text_atomic(folder / MARKER, json.dumps(record, sort_keys=True) + "\n")


def marked_kind(folder: Path) -> str | None:
    """The kind recorded in `folder`'s marker, or None without a readable one."""
    try:
        record = json.loads((folder / MARKER).read_text())
    except (OSError, ValueError):
        return None
    return record.get("kind") if isinstance(record, dict) else None


def is_ours(folder: Path, kind: str, legacy: Callable[[Path], bool] | None = None) -> bool:
    """Whether `folder` is a defonet output of `kind`: marked so, or (written before markers)
    recognised by `legacy`."""
    found = marked_kind(folder)
    if found is not None:
        return found == kind
    return bool(legacy and legacy(folder))


def check_replaceable(out_dir: str | Path, kind: str, setting: str,
                      legacy: Callable[[Path], bool] | None = None) -> Path:
    """Refuse, in one line, to write over `out_dir` unless it is absent or our own `kind`."""
    out_dir = Path(out_dir)
    if out_dir.is_symlink() or (out_dir.exists() and not out_dir.is_dir()):
        raise UserError(f"{setting}={out_dir}: exists and is not a folder defonet wrote; "
                        f"refusing to replace it (choose another {setting})")
    # An empty folder holds nothing to lose (DVC, for one, empties an output's folder first).
    if out_dir.is_dir() and any(out_dir.iterdir()) and not is_ours(out_dir, kind, legacy):
        raise UserError(f"{setting}={out_dir}: the folder exists and was not written by defonet "
                        f"as a {kind} (no {MARKER}); refusing to replace it and what it holds "
                        f"(choose another {setting}, or remove the folder yourself)")
    return out_dir


def _pid_is_running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):  # someone else's live process, or not a pid
        return True
    return True


def _sibling_pid(sibling: Path, tag: str) -> int | None:
    """The writer's pid in `<name><tag><pid>-<token>`, or None if the name is not ours."""
    pid, _, token = sibling.name.rpartition(tag)[2].partition("-")
    return int(pid) if pid.isdigit() and token and token.isalnum() else None


def remove_abandoned_siblings(out_dir: Path) -> None:
    """A writer killed with -9 cannot clean up: remove the staging and retired folders of writers
    that no longer run, and only those that carry the marker (pids are per host, so an output on
    a shared disk should not be written by two hosts at once)."""
    for tag in (STAGING, RETIRED):
        for sibling in out_dir.parent.glob(f"{out_dir.name}{tag}*"):
            pid = _sibling_pid(sibling, tag)
            if (pid is not None and sibling.is_dir() and not sibling.is_symlink()
                    and marked_kind(sibling) is not None and not _pid_is_running(pid)):
                shutil.rmtree(sibling, ignore_errors=True)


def _sibling(out_dir: Path, tag: str) -> Path:
    return out_dir.with_name(f"{out_dir.name}{tag}{os.getpid()}-{secrets.token_hex(4)}")


def new_staging(out_dir: Path, kind: str) -> Path:
    """A fresh, marked staging folder beside `out_dir` (after clearing abandoned ones)."""
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    remove_abandoned_siblings(out_dir)
    staging = _sibling(out_dir, STAGING)
    staging.mkdir()
    mark(staging, kind)
    return staging


def replace_folder(staging: Path, out_dir: Path) -> None:
    """Move a finished `staging` folder to `out_dir`, retiring any old one only after the new
    one is in place, so readers see the old folder or the new one, never a half. The caller has
    checked (`check_replaceable`) that an existing `out_dir` is ours."""
    if out_dir.exists():
        retired = _sibling(out_dir, RETIRED)
        os.replace(out_dir, retired)
        os.replace(staging, out_dir)
        shutil.rmtree(retired, ignore_errors=True)
    else:
        os.replace(staging, out_dir)


@contextlib.contextmanager
def staged_folder(out_dir: str | Path, kind: str, setting: str,
                  legacy: Callable[[Path], bool] | None = None) -> Iterator[Path]:
    """Build a folder output: yields a marked staging folder, swapped into `out_dir` on a clean
    exit (refused up front if `out_dir` is not ours), removed on any error."""
    out_dir = check_replaceable(out_dir, kind, setting, legacy)
    staging = new_staging(out_dir, kind)
    try:
        yield staging
        replace_folder(staging, out_dir)
    except BaseException as exc:
        shutil.rmtree(staging, ignore_errors=True)
        if isinstance(exc, OSError):
            # Name the user's output, not the staging folder that is gone by now.
            inside = exc.filename and Path(str(exc.filename)).is_relative_to(staging)
            exc.filename = str(out_dir / Path(str(exc.filename)).relative_to(staging)) if inside \
                else exc.filename
            name_the_output(exc, out_dir)
        raise
