import re
import subprocess
import sys
from pathlib import Path

import pytest

import defonet
from defonet.errors import UserError, run_guarded

ROOT = Path(__file__).resolve().parents[1]


def test_version_is_exposed_and_matches_installed_metadata():
    from importlib.metadata import version

    assert re.fullmatch(r"\d+\.\d+\.\d+", defonet.__version__)
    assert version("defonet") == defonet.__version__


def test_cli_reports_version():
    out = subprocess.run([sys.executable, "-m", "defonet.cli", "--version"], capture_output=True, text=True)
    assert out.returncode == 0
    assert out.stdout.strip() == f"defonet {defonet.__version__}"


def test_cli_without_command_fails_with_usage():
    out = subprocess.run([sys.executable, "-m", "defonet.cli"], capture_output=True, text=True)
    assert out.returncode != 0
    assert "usage" in out.stderr.lower()


def test_user_errors_become_one_line_and_exit_code_2(capsys):
    def broken():
        raise UserError("material 'unobtainium' is unknown;\n known: steel")

    with pytest.raises(SystemExit) as info:
        run_guarded(broken, program="prog")
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith("prog: error: material 'unobtainium' is unknown; known: steel")


def test_a_bug_is_one_line_naming_a_log_that_holds_the_traceback(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("DEFONET_LOG_DIR", str(tmp_path / "logs"))

    def buggy():
        return {}["missing key"]

    with pytest.raises(SystemExit) as info:
        run_guarded(buggy, program="prog")
    assert info.value.code == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("prog: internal error: KeyError: 'missing key'")
    logs = list((tmp_path / "logs").iterdir())
    assert len(logs) == 1 and str(logs[0]) in err
    text = logs[0].read_text()
    assert "Traceback (most recent call last)" in text and "buggy" in text


def test_a_full_disk_is_one_line_naming_the_file(capsys, tmp_path, monkeypatch):
    import errno

    monkeypatch.setenv("DEFONET_LOG_DIR", str(tmp_path / "logs"))

    def disk_full():
        raise OSError(errno.ENOSPC, "No space left on device", "data/datasets/bridge/shard-3.npz")

    with pytest.raises(SystemExit) as info:
        run_guarded(disk_full, program="simulate")
    assert info.value.code == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith("simulate: error: No space left on device: "
                          "data/datasets/bridge/shard-3.npz")


def test_product_never_refers_to_shared_folder():
    """Users have no workplace folder beside the clone; the product must not reach for one."""
    # Built from parts so this test does not itself contain the path it forbids.
    forbidden = ("/".join(["..", "shared"]), "/".join(["", "work", "shared"]))
    candidates = [ROOT / name for name in ("Makefile", "pyproject.toml", "dvc.yaml",
                                           "params.yaml", ".ci/run")]
    for folder in ("src", "conf", "tests", "benchmarks", "notebooks", "sweeps", "docs"):
        candidates += [p for p in (ROOT / folder).rglob("*") if p.is_file() and p.suffix in
                       {".py", ".yaml", ".yml", ".md", ".toml", ".ipynb", ".json"}]
    offenders = [str(path) for path in candidates if path.is_file()
                 and any(word in path.read_text(errors="ignore") for word in forbidden)]
    assert not offenders


def test_layers_import_one_way():
    """physics → geometry → data → models → evaluation/planning: nothing imports from above."""
    order = ["physics", "geometry", "data", "models", "evaluation", "planning"]
    rank = {name: i for i, name in enumerate(order)}
    rank["planning"] = rank["evaluation"]  # siblings at the top
    pattern = re.compile(r"^\s*(?:from|import)\s+defonet\.(\w+)", re.MULTILINE)
    violations = []
    for layer in order:
        for path in (ROOT / "src" / "defonet" / layer).rglob("*.py"):
            for target in pattern.findall(path.read_text()):
                if target in rank and rank[target] > rank[layer]:
                    violations.append(f"{path.relative_to(ROOT)} imports defonet.{target}")
    assert not violations, violations
