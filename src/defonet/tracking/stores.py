"""A new sqlite store appears whole or not at all.

MLflow and Optuna build a new sqlite store's schema on first use, MLflow through a chain of
some forty migrations. A process killed in the middle (kill -9, the out-of-memory killer, a
closed laptop lid) used to leave the store half-migrated, and every later command failed on it
("table … already exists"; found by `make faults`). So a store that does not exist yet is built
in a temporary sibling file and linked into place only once complete. `os.link` refuses to
replace an existing file: when two processes build at once, the first to finish wins and the
other's copy is dropped, so a store that is already in use is never replaced.
"""

from __future__ import annotations

import contextlib
import os
import re
import secrets
import time
from collections.abc import Callable
from pathlib import Path
from urllib.parse import unquote

from defonet.tracking.processes import HOST_TAG, pid_alive, worker_identity

_SQLITE = "sqlite:///"
#: Marks the temporary build file of a store: `.<store>.defonet-init-<host>-<pid>-<token>`.
BUILD_MARK = ".defonet-init-"
#: A build file this old was left by a killed build on whatever host (a build takes seconds).
STALE_BUILD_S = 600.0


def sqlite_file(uri: str) -> Path | None:
    """The database file of a `sqlite:///…` URI (relative to the working directory; four
    slashes for an absolute path), or None for another store or an in-memory database."""
    if not uri.startswith(_SQLITE):
        return None
    database = unquote(uri[len(_SQLITE):].split("?")[0])
    if database in ("", ":memory:"):
        return None
    return Path(database)


def _sqlite_uri(path: Path, like: str) -> str:
    """`path` as a sqlite URI, with the query string (driver options) of `like`."""
    query = like.split("?", 1)[1] if "?" in like else ""
    return _SQLITE + str(path.resolve()) + (f"?{query}" if query else "")


def _build_file(store: Path) -> Path:
    host, pid = worker_identity().values()
    return store.with_name(f".{store.name}{BUILD_MARK}{host}-{pid}-{secrets.token_hex(8)}")


#: <host>-<pid>-<token>, and sqlite's own side files of the build (journal, WAL)
_BUILD_OWNER = re.compile(r"(?P<host>.+)-(?P<pid>\d+)-[0-9a-f]{16}(-journal|-wal|-shm)?")


def _left_by_a_dead_build(build_file: Path, prefix: str) -> bool:
    owner = _BUILD_OWNER.fullmatch(build_file.name[len(prefix):])
    if owner and owner["host"] == worker_identity()[HOST_TAG]:
        return not pid_alive(int(owner["pid"]))
    return time.time() - build_file.stat().st_mtime > STALE_BUILD_S


def _remove_dead_builds(store: Path) -> None:
    """Build files of killed builds: by this host's dead processes, or old ones of others."""
    prefix = f".{store.name}{BUILD_MARK}"
    for leftover in store.parent.glob(prefix + "*"):
        with contextlib.suppress(OSError):
            if _left_by_a_dead_build(leftover, prefix):
                leftover.unlink()


def create_whole(uri: str, build: Callable[[str], None]) -> None:
    """Make sure the sqlite store at `uri` exists with a complete schema: if its file is
    missing, `build(temporary_uri)` creates the schema in a sibling file, which is then linked
    into place. Other stores, and a file that already exists, are left to their library."""
    store = sqlite_file(uri)
    if store is None or store.exists() or not store.parent.is_dir():
        return
    _remove_dead_builds(store)
    partial = _build_file(store)
    try:
        build(_sqlite_uri(partial, uri))
        with contextlib.suppress(FileExistsError):  # another process finished first: use its
            os.link(partial, store)
    finally:
        for side in ("", "-journal", "-wal", "-shm"):
            partial.with_name(partial.name + side).unlink(missing_ok=True)


def _build_mlflow_store(uri: str) -> None:
    import logging

    from mlflow.tracking import MlflowClient

    # "Creating initial MLflow database tables…" is about the temporary file: not news.
    logger = logging.getLogger("mlflow.store.db.utils")
    level = logger.level
    logger.setLevel(logging.WARNING)
    try:
        client = MlflowClient(tracking_uri=uri)
        client.search_experiments(max_results=1)  # the store (and its schema) is made here
        engine = getattr(getattr(client, "_tracking_client", None), "store", None)
        with contextlib.suppress(AttributeError):
            engine.engine.dispose()  # close the file before it is linked and unlinked
    finally:
        logger.setLevel(level)


def ensure_mlflow_store(uri: str) -> None:
    """A new sqlite MLflow store is created whole (see the module's docstring)."""
    create_whole(uri, _build_mlflow_store)


def mlflow_client(uri: str):
    """An `MlflowClient` on `uri`, whose sqlite store, when new, was created whole, and whose
    calls report a tracking server that cannot be reached in one line (`tracking.remote`)."""
    from mlflow.tracking import MlflowClient

    from defonet.tracking.remote import ReachableClient

    ensure_mlflow_store(uri)
    return ReachableClient(MlflowClient(tracking_uri=uri), uri)
