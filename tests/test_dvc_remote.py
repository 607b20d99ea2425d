"""A DVC remote (a local folder standing in for S3/SSH/GCS): push a stage's output, wipe the
cache and the output, pull them back, and `dvc repro` reuses the pulled output without rerunning
the stage. Runs the real `dvc` command of the environment in a throwaway git repository."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

DVC = Path(sys.executable).parent / "dvc"
STAGE = """\
stages:
  square:
    cmd: {python} square.py
    deps:
      - square.py
      - numbers.txt
    outs:
      - squares.txt
"""
SCRIPT = """\
from pathlib import Path

numbers = [int(n) for n in Path("numbers.txt").read_text().split()]
Path("squares.txt").write_text("".join(f"{n * n}\\n" for n in numbers))
with open("executions.log", "a") as log:  # not an output: counts how often the stage ran
    log.write("ran\\n")
"""


def dvc(repo: Path, *args: str) -> str:
    env = dict(os.environ, DVC_NO_ANALYTICS="1", DVC_SITE_CACHE_DIR=str(repo.parent / "site"),
               GIT_CONFIG_NOSYSTEM="1", HOME=str(repo.parent / "home"))
    proc = subprocess.run([str(DVC), *args], cwd=repo, env=env, capture_output=True, text=True,
                          timeout=180)
    assert proc.returncode == 0, f"dvc {' '.join(args)}: {proc.stdout[-1500:]}{proc.stderr[-1500:]}"
    return proc.stdout + proc.stderr


@pytest.mark.skipif(not DVC.is_file(), reason="dvc is not installed in this environment")
def test_push_wipe_pull_and_repro_reuses_the_remote_copy(tmp_path):
    repo, remote = tmp_path / "repo", tmp_path / "remote"
    repo.mkdir()
    (tmp_path / "home").mkdir()
    subprocess.run(["git", "init", "-q"], cwd=repo, check=True,
                   env=dict(os.environ, HOME=str(tmp_path / "home")))
    dvc(repo, "init", "-q")
    (repo / "square.py").write_text(SCRIPT)
    (repo / "numbers.txt").write_text("1\n2\n3\n12\n")
    (repo / "dvc.yaml").write_text(STAGE.format(python=sys.executable))

    dvc(repo, "repro")
    assert (repo / "squares.txt").read_text() == "1\n4\n9\n144\n"
    assert (repo / "executions.log").read_text().count("ran") == 1
    assert (repo / "dvc.lock").is_file()

    dvc(repo, "remote", "add", "-d", "local", str(remote))
    dvc(repo, "push")
    assert any(p.is_file() for p in remote.rglob("*"))  # the output now lives in the remote

    # A fresh clone's view: no cache, no output (only dvc.yaml + dvc.lock, as git would hold).
    shutil.rmtree(repo / ".dvc" / "cache")
    (repo / "squares.txt").unlink()
    dvc(repo, "pull")
    assert (repo / "squares.txt").read_text() == "1\n4\n9\n144\n"

    out = dvc(repo, "repro")
    assert (repo / "executions.log").read_text().count("ran") == 1, out  # reused, not rerun
    assert "didn't change" in out or "up to date" in out.lower()
    # ... while a real change does rerun it.
    (repo / "numbers.txt").write_text("5\n")
    dvc(repo, "repro")
    assert (repo / "squares.txt").read_text() == "25\n"
    assert (repo / "executions.log").read_text().count("ran") == 2
