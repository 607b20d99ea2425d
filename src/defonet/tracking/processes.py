"""Which process owns a run or a file: its host name and pid, and whether it still lives."""

from __future__ import annotations

import os

#: Tags naming the process that owns a run, so a run left RUNNING by a killed process can be
#: told from one that is still going (`defonet.tracking.close_dead_runs`).
HOST_TAG, PID_TAG = "worker_host", "worker_pid"


def worker_identity() -> dict:
    """This process: its host name and pid."""
    return {HOST_TAG: os.uname().nodename, PID_TAG: os.getpid()}


def pid_alive(pid: int) -> bool:
    """Whether a process with this pid exists on this host (one of another user counts)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
