"""A new sqlite store (MLflow's, Optuna's) appears whole or not at all: a process killed while
it builds the schema leaves no half-migrated store behind, and the next command builds a good
one (`make faults` found sweeps failing for good on "table … already exists" after such a kill).
"""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from defonet.tracking.stores import BUILD_MARK, create_whole, ensure_mlflow_store, mlflow_client
from factories import subprocess_env
from process_support import kill_group, start_process


def tables(path: Path) -> set[str]:
    with sqlite3.connect(path) as db:
        return {row[0] for row in db.execute("select name from sqlite_master where type='table'")}


def build_files(store: Path) -> list[str]:
    return sorted(p.name for p in store.parent.iterdir() if BUILD_MARK in p.name)


def test_a_new_mlflow_store_is_built_whole_and_then_used_in_place(tmp_path):
    store = tmp_path / "mlflow.db"
    client = mlflow_client(f"sqlite:///{store}")
    experiment_id = client.create_experiment("e")
    assert {"experiments", "runs", "metrics", "alembic_version"} <= tables(store)
    assert build_files(store) == []
    inode = store.stat().st_ino
    ensure_mlflow_store(f"sqlite:///{store}")  # an existing store is left as it is
    assert store.stat().st_ino == inode
    assert mlflow_client(f"sqlite:///{store}").get_experiment(experiment_id).name == "e"


def test_an_interrupted_build_leaves_no_store_and_no_build_file(tmp_path):
    store = tmp_path / "mlflow.db"

    def crash_half_way(uri: str) -> None:
        path = Path(uri[len("sqlite:///"):])
        with sqlite3.connect(path) as db:
            db.execute("create table experiments (id integer)")  # a first migration, then…
        raise OSError("database or disk is full")

    with pytest.raises(OSError, match="disk is full"):
        create_whole(f"sqlite:///{store}", crash_half_way)
    assert not store.exists() and build_files(store) == []
    mlflow_client(f"sqlite:///{store}").create_experiment("after")  # the next command: whole
    assert "runs" in tables(store)


def test_a_store_another_process_finished_first_is_kept(tmp_path):
    store = tmp_path / "optuna.db"

    def racing_build(uri: str) -> None:
        sqlite3.connect(Path(uri[len("sqlite:///"):])).execute("create table mine (x)").close()
        with sqlite3.connect(store) as db:  # the other process links its store meanwhile
            db.execute("create table theirs (x)")

    create_whole(f"sqlite:///{store}", racing_build)
    assert tables(store) == {"theirs"}
    assert build_files(store) == []


def test_build_files_of_dead_builds_are_removed_and_nothing_else(tmp_path):
    store = tmp_path / "mlflow.db"
    host = os.uname().nodename
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()
    leftovers = {
        "dead": f".mlflow.db{BUILD_MARK}{host}-{dead}-0123456789abcdef",
        "alive": f".mlflow.db{BUILD_MARK}{host}-{os.getppid()}-0123456789abcdef",
        "other host, fresh": f".mlflow.db{BUILD_MARK}elsewhere-1-0123456789abcdef",
        "other host, old": f".mlflow.db{BUILD_MARK}elsewhere-2-0123456789abcdef",
        "the user's": "mlflow.db.defonet-init-notes.txt",
    }
    for name in leftovers.values():
        (tmp_path / name).write_text("x")
    an_hour_ago = time.time() - 3600
    os.utime(tmp_path / leftovers["other host, old"], (an_hour_ago, an_hour_ago))
    ensure_mlflow_store(f"sqlite:///{store}")
    left = {p.name for p in tmp_path.iterdir()}
    assert leftovers["dead"] not in left and leftovers["other host, old"] not in left
    assert {leftovers["alive"], leftovers["other host, fresh"], leftovers["the user's"],
            "mlflow.db"} <= left


def test_a_new_optuna_store_is_built_whole(tmp_path):
    from defonet.sweeps.runner import _build_optuna_store

    store = tmp_path / "optuna.db"
    create_whole(f"sqlite:///{store}", _build_optuna_store)
    assert {"studies", "trials", "alembic_version"} <= tables(store)
    assert build_files(store) == []


BUILDER = """
import sys
from defonet.tracking.stores import ensure_mlflow_store
ensure_mlflow_store(sys.argv[1])
"""


def start_build(argv: list[str], store: Path, cwd: Path) -> tuple[subprocess.Popen, float]:
    """Start a builder; return it once its build file exists, and when that was."""
    proc = start_process(argv, cwd, cwd / f"{store.name}.log", env=subprocess_env())
    deadline = time.monotonic() + 120
    while not build_files(store) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    return proc, time.monotonic()


def test_a_build_killed_mid_migration_leaves_no_store_and_the_next_command_works(tmp_path):
    """kill -9 at two moments while the build file exists (the schema is being migrated in
    it): the store is absent after each, and the next client builds a whole one."""
    import mlflow.tracking  # noqa: F401 - imported before the clock starts

    reference = tmp_path / "reference.db"
    started = time.monotonic()
    ensure_mlflow_store(f"sqlite:///{reference}")  # how long a build takes, here and now
    window_s = time.monotonic() - started
    assert "runs" in tables(reference)

    mid_build = 0
    for k, fraction in enumerate((0.05, 0.5)):
        store = tmp_path / f"mlflow-{k}.db"
        victim, appeared = start_build([sys.executable, "-c", BUILDER, f"sqlite:///{store}"],
                                          store, tmp_path)
        time.sleep(max(0.0, appeared + fraction * window_s - time.monotonic()))
        landed = victim.poll() is None and bool(build_files(store))
        kill_group(victim)
        if landed:
            mid_build += 1
            assert not store.exists(), "a half-built store was left in place"
        mlflow_client(f"sqlite:///{store}").create_experiment("after the kill")
        assert tables(store) == tables(reference)
        assert build_files(store) == []  # the killed build's file is gone with its process
    assert mid_build >= 1, f"no kill landed mid-build (a build took {window_s:.2f} s)"
