"""No command replaces or deletes a folder it did not make; files get ordinary permissions."""

import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from defonet import outputs
from defonet.data.dataset import open_dataset, write_dataset
from defonet.errors import UserError
from defonet.evaluation.report import check_report_out
from defonet.training import _check_fresh_start
from factories import folder_bytes
from test_dataset_format import FIELDS, GRID, make_samples

ROOT = Path(__file__).resolve().parents[1]


def _user_folder(path: Path) -> dict[str, bytes]:
    path.mkdir(parents=True)
    (path / "thesis.tex").write_text("three years of work\n")
    (path / "data.csv").write_text("1,2,3\n")
    return folder_bytes(path)



def test_a_dataset_never_replaces_a_folder_that_is_not_a_dataset(tmp_path):
    mine = tmp_path / "mine"
    before = _user_folder(mine)
    with pytest.raises(UserError, match="was not written by defonet") as info:
        write_dataset(mine, make_samples(), GRID, FIELDS, overwrite=True)
    assert str(mine) in str(info.value) and "\n" not in str(info.value)
    assert folder_bytes(mine) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine"]  # no staging left behind


def test_a_dataset_replaces_its_own_and_a_pre_marker_dataset(tmp_path):
    out = tmp_path / "ds"
    write_dataset(out, make_samples(3), GRID, FIELDS)
    assert outputs.marked_kind(out) == "dataset"
    write_dataset(out, make_samples(5), GRID, FIELDS, overwrite=True)
    assert len(open_dataset(out)) == 5
    # A dataset written before the marker existed is still recognised as ours.
    (out / outputs.MARKER).unlink()
    write_dataset(out, make_samples(4), GRID, FIELDS, overwrite=True)
    assert len(open_dataset(out)) == 4 and outputs.marked_kind(out) == "dataset"


def test_a_file_where_the_output_folder_should_be_is_refused(tmp_path):
    target = tmp_path / "notes.txt"
    target.write_text("keep me\n")
    with pytest.raises(UserError, match="not a folder"):
        write_dataset(target, make_samples(), GRID, FIELDS, overwrite=True)
    assert target.read_text() == "keep me\n"


def test_lookalike_sibling_folders_of_a_user_are_kept(tmp_path):
    out = tmp_path / "ds"
    dead_pid = 2**22 + 12345  # above Linux's default pid_max: no such process
    lookalikes = [tmp_path / f"ds.old-{dead_pid}", tmp_path / f"ds.partial-{dead_pid}",
                  tmp_path / f"ds.partial-{dead_pid}-abc123"]
    contents = {p: _user_folder(p) for p in lookalikes}
    # An abandoned staging folder of ours (marked, writer gone) is cleaned.
    ours = tmp_path / f"ds.partial-{dead_pid}-deadbeef"
    ours.mkdir()
    outputs.mark(ours, "dataset")
    write_dataset(out, make_samples(), GRID, FIELDS)
    assert not ours.exists()
    for path, before in contents.items():
        assert folder_bytes(path) == before
    # The staging folder of a writer that still runs (this process) is left alone.
    live = tmp_path / f"ds.partial-{os.getpid()}-cafe01"
    live.mkdir()
    outputs.mark(live, "dataset")
    write_dataset(out, make_samples(), GRID, FIELDS, overwrite=True)
    assert live.exists()


def test_an_evaluation_report_replaces_only_a_report(tmp_path):
    mine = tmp_path / "results"
    before = _user_folder(mine)
    with pytest.raises(UserError, match="evaluate.out_dir=.*results.*not written by defonet"):
        check_report_out(mine)
    assert folder_bytes(mine) == before
    # A report folder from before the marker: exactly evaluate's own files.
    old = tmp_path / "eval"
    (old / "plots").mkdir(parents=True)
    for name in ("metrics.json", "summary.md", "per_sample.json"):
        (old / name).write_text("{}\n")
    assert check_report_out(old) == old
    (old / "my_notes.md").write_text("mine\n")
    with pytest.raises(UserError):
        check_report_out(old)
    # An empty folder (DVC empties an output's folder before rerunning its stage) is fine.
    (tmp_path / "empty").mkdir()
    assert check_report_out(tmp_path / "empty") == tmp_path / "empty"


def test_evaluate_into_a_user_folder_exits_with_one_line_and_touches_nothing(tmp_path):
    mine = tmp_path / "results"
    before = _user_folder(mine)
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    result = subprocess.run(
        [sys.executable, str(ROOT / "src" / "evaluate.py"), "+experiment=bridge",
         f"evaluate.out_dir={mine}", "logger=none"],
        capture_output=True, text=True, env=env, timeout=300, cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and str(mine) in lines[0] and "Traceback" not in result.stderr
    assert folder_bytes(mine) == before


def test_simulate_with_overwrite_into_a_user_folder_refuses_before_any_work(tmp_path):
    mine = tmp_path / "data"
    before = _user_folder(mine)
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    result = subprocess.run(
        [sys.executable, str(ROOT / "src" / "simulate.py"), "dataset=tiny", f"out={mine}",
         "overwrite=true"], capture_output=True, text=True, env=env, timeout=300)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "not written by defonet" in lines[0]
    assert folder_bytes(mine) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data"]


def test_a_fresh_training_refuses_a_folder_holding_a_model(tmp_path):
    model_dir = tmp_path / "bridge"
    model_dir.mkdir()
    (model_dir / "generator.pt").write_bytes(b"trained for an hour")
    cfg = OmegaConf.create({"overwrite": False})
    with pytest.raises(UserError, match="ckpt_path=last.*overwrite=true"):
        _check_fresh_start(cfg, model_dir, resume=None)
    _check_fresh_start(cfg, model_dir, resume=model_dir / "lightning" / "last.ckpt")
    _check_fresh_start(OmegaConf.create({"overwrite": True}), model_dir, resume=None)
    _check_fresh_start(cfg, tmp_path / "empty", resume=None)
    assert (model_dir / "generator.pt").read_bytes() == b"trained for an hour"


def test_atomic_files_get_ordinary_permissions_not_a_temp_files(tmp_path):
    old = os.umask(0o022)
    try:
        path = outputs.write_text_atomic(tmp_path / "sub" / "metrics.json", "{}\n")
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    assert path.read_text() == "{}\n"
    assert [p.name for p in path.parent.iterdir()] == ["metrics.json"]


def test_a_failed_atomic_write_leaves_the_old_file_and_no_temp(tmp_path):
    path = tmp_path / "model.pt"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError), outputs.atomic_path(path) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("disk full")
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["model.pt"]
