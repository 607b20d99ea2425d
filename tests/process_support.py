"""Processes the reliability tests kill: each a real entry script in its own process group, so
a SIGKILL reaches its joblib/loky workers too (no handler runs: what a power cut or the OOM
killer does). No tests here."""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path


def start_process(argv: list[str], cwd: Path, log: Path, env: dict[str, str]) -> subprocess.Popen:
    handle = log.open("w")
    return subprocess.Popen(argv, cwd=cwd, env=env, stdout=handle, stderr=subprocess.STDOUT,
                            start_new_session=True)


def kill_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(timeout=30)
