"""Hydra's standard command line on every entry script (defonet.entry): --help, --cfg, --info
and -m behave as a Hydra user expects, and a mistake is still one line and a non-zero exit."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from defonet.entry import expand_multirun, parse_args
from defonet.errors import ConfigError, UserError
from factories import make_dataset, tiny_train_overrides

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = ["train", "simulate", "evaluate", "sweep", "import_dataset"]


def script_main(name: str):
    """The `main` of src/<name>.py, loaded without running it as __main__."""
    import runpy

    return runpy.run_path(str(ROOT / "src" / f"{name}.py"), run_name=f"{name}_entry")["main"]


def run_script(name: str, *args: str) -> subprocess.CompletedProcess:
    """`python src/<name>.py ARGS` in this process (its `__main__` block, exit code, both
    streams): a new interpreter per case would cost ~3 s of imports each."""
    import contextlib
    import io
    import runpy

    out, err = io.StringIO(), io.StringIO()
    saved, code = sys.argv, 0
    sys.argv = [str(ROOT / "src" / f"{name}.py"), *args]
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            runpy.run_path(sys.argv[0], run_name="__main__")
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
    finally:
        sys.argv = saved
    return subprocess.CompletedProcess([name, *args], code, out.getvalue(), err.getvalue())


def test_help_and_a_mistake_behave_the_same_in_a_real_process():
    script = str(ROOT / "src" / "train.py")
    shown = subprocess.run([sys.executable, script, "--help"], capture_output=True, text=True,
                           timeout=300, cwd=ROOT)
    assert shown.returncode == 0 and "model: compact, paper, slim*" in shown.stdout
    wrong = subprocess.run([sys.executable, script, "--bogus"], capture_output=True, text=True,
                           timeout=300, cwd=ROOT)
    assert wrong.returncode == 2 and wrong.stderr.strip().splitlines() == [
        "train: error: unrecognized arguments: --bogus (see --help)"]


@pytest.mark.parametrize("script", SCRIPTS)
def test_help_lists_the_config_groups_with_their_defaults(script):
    result = run_script(script, "--help")
    assert result.returncode == 0, result.stderr
    assert f"usage: python src/{script}.py" in result.stdout
    assert "== Configuration groups" in result.stdout and "--cfg job|hydra|all" in result.stdout
    expected = {"train": "model: compact, paper, slim*", "evaluate": "+experiment: bridge",
                "simulate": "dataset: bridge*", "sweep": "sweep: base, beta_ablation, condition_layer_ablation",
                "import_dataset": "source: comsol, tfrecord*"}[script]
    assert expected in result.stdout


def test_cfg_job_prints_the_model_a_hand_run_trains():
    result = run_script("train", "+experiment=generalisation", "--cfg", "job")
    assert result.returncode == 0, result.stderr
    cfg = yaml.safe_load(result.stdout)
    assert cfg["model"]["name"] == "slim" and cfg["data"]["batch_size"] == 2
    assert cfg["experiment_name"] == "generalisation"
    assert cfg["data"]["path"] == "data/datasets/generalisation"
    assert "hydra" not in cfg
    # Unresolved by default, as Hydra prints it; --resolve resolves; -p selects one node.
    assert cfg["paths"]["model_dir"] == "${run_dir}"
    assert cfg["run_dir"] == "outputs/${experiment_name}/${now:%Y-%m-%d}/${now:%H-%M-%S}"
    paths = run_script("train", "+experiment=foam", "run_dir=outputs/foam/mine", "--cfg", "job",
                       "--resolve", "-p", "paths")
    assert yaml.safe_load(paths.stdout.split("\n", 1)[1]) == {"model_dir": "outputs/foam/mine"}


def test_cfg_hydra_and_all_hold_hydra_s_node_with_the_group_choices():
    hydra = yaml.safe_load(run_script("train", "profile=gpu", "--cfg", "hydra").stdout)
    choices = hydra["hydra"]["runtime"]["choices"]
    assert choices["profile"] == "gpu" and choices["model"] == "paper"
    everything = yaml.safe_load(run_script("train", "--cfg", "all").stdout)
    assert "hydra" in everything and everything["model"]["name"] == "slim"


def test_info_names_the_search_path_and_the_chosen_options():
    result = run_script("train", "+experiment=bridge", "--info")
    assert result.returncode == 0, result.stderr
    assert "conf (defonet)" in result.stdout
    assert "experiment: bridge" in result.stdout and "optim: fast" in result.stdout


@pytest.mark.parametrize("args, culprit", [
    (["--bogus"], "--bogus"),
    (["--cfg", "yaml"], "--cfg"),
    (["--cfg", "job", "model=nope"], "model/nope"),
    (["--cfg", "job", "-p", "no.such.node"], "no.such.node"),
    (["-m", "seed=interval(0,1)"], "interval"),
    (["-m", "model=glob(zz*)"], "glob"),
    (["-m", "-r", "seed=0"], "--run"),
])
def test_a_mistake_on_the_command_line_is_one_line(args, culprit):
    result = run_script("train", *args)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and culprit in lines[0] and lines[0].startswith("train: error:")


def test_multirun_expands_like_hydra_s_basic_sweeper():
    jobs = expand_multirun(["+experiment=bridge", "seed=0,1", "loss.beta=range(1,3)",
                            "model=glob(s*)"])
    assert [job.overrides for job in jobs] == [
        ("+experiment=bridge", "seed=0", "loss.beta=1", "model=slim"),
        ("+experiment=bridge", "seed=0", "loss.beta=2", "model=slim"),
        ("+experiment=bridge", "seed=1", "loss.beta=1", "model=slim"),
        ("+experiment=bridge", "seed=1", "loss.beta=2", "model=slim"),
    ]
    assert jobs[3].dirname == "seed=1,loss.beta=2,model=slim"
    assert expand_multirun(["seed=3"])[0].dirname == "job0"  # nothing swept: one job
    with pytest.raises(ConfigError):
        expand_multirun(["seed=[0,"])
    with pytest.raises(UserError):
        parse_args(["--info", "everything"], "train")


def _hand_overrides(dataset, work: Path, *extra: str) -> list[str]:
    """The tiny training with its model folder left to the run (no paths.model_dir)."""
    return [o for o in tiny_train_overrides(dataset, work, *extra)
            if not o.startswith("paths.model_dir=")]


def test_multirun_trains_one_model_per_seed_in_its_own_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # run and sweep folders are relative to where a run starts
    dataset = make_dataset(tmp_path / "data", n_test=2)
    overrides = _hand_overrides(dataset, tmp_path, "trainer.max_epochs=1", "logger=none")
    assert script_main("train")(["-m", *overrides, "seed=0,1"]) == 0
    # Hydra's sweep dir, multirun/<experiment>/<date>/<time>, one sub-folder per job.
    (root,) = (tmp_path / "multirun" / "bridge").glob("*/*")
    for seed in (0, 1):
        job = root / f"seed={seed}"
        assert (job / "generator.pt").is_file()
        saved = yaml.safe_load((job / "train_config.yaml").read_text())
        assert saved["seed"] == seed and saved["paths"]["model_dir"] == str(job.relative_to(tmp_path))
    assert not (tmp_path / "outputs").exists()  # no single-run folder besides
    index = yaml.safe_load((root / "multirun.yaml").read_text())
    assert [job["dirname"] for job in index["jobs"]] == ["seed=0", "seed=1"]
    # The generators differ: each job trained from its own seed.
    first, second = ((root / f"seed={s}" / "generator.pt").read_bytes() for s in (0, 1))
    assert first != second
    # `evaluate.py -m` over that sweep folder scores each job's model, a report per job.
    assert script_main("evaluate")(["-m", "+experiment=bridge", f"data.path={dataset}",
                                    f"paths.model_dir={root}", "seed=0,1",
                                    "evaluate.autoencoder_checkpoint=null",
                                    "evaluate.profile_cases=1", "evaluate.render_cases=1"]) == 0
    (reports,) = [p for p in (tmp_path / "multirun" / "bridge").glob("*/*") if p != root]
    for seed in (0, 1):
        scored = yaml.safe_load((reports / f"seed={seed}" / "metrics.json").read_text())
        assert Path(scored["checkpoint"]) == root / f"seed={seed}" / "generator.pt"


def test_a_bad_value_in_any_multirun_job_stops_before_the_first_trains(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    dataset = make_dataset(tmp_path / "data", n_train=4, n_val=2)
    overrides = _hand_overrides(dataset, tmp_path, "trainer.max_epochs=1", "logger=none")
    with pytest.raises(ConfigError):
        script_main("train")(["-m", *overrides, "model=slim,nope"])
    assert not (tmp_path / "multirun").exists()  # the sweep folder made for it is gone again


def test_a_multirun_into_one_named_folder_is_refused_before_any_job(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    dataset = make_dataset(tmp_path / "data", n_train=4, n_val=2)
    overrides = tiny_train_overrides(dataset, tmp_path, "logger=none")  # names paths.model_dir
    with pytest.raises(ConfigError, match=r"paths.model_dir=.*jobs 1 and 2 .*both write"):
        script_main("train")(["-m", *overrides, "seed=0,1"])
    assert not (tmp_path / "model").exists() and not (tmp_path / "multirun").exists()


def test_third_party_tips_are_dropped_by_their_text_and_other_lines_still_show(caplog):
    import logging

    from defonet.entry import silence_third_party_tips

    silence_third_party_tips()
    silence_third_party_tips()  # twice, as a sweep's trials would: one filter per logger
    pyfunc = logging.getLogger("mlflow.pyfunc")
    assert len(pyfunc.filters) == 1
    with caplog.at_level(logging.INFO):
        pyfunc.info("Validating input example against model signature")
        pyfunc.info("model logged")
        logging.getLogger("lightning.pytorch.utilities.rank_zero").info(
            "💡 Tip: For seamless cloud logging, try installing [litlogger](https://x)")
        logging.getLogger("lightning.pytorch.utilities.rank_zero").info("GPU available: False")
    assert [r.getMessage() for r in caplog.records] == ["model logged", "GPU available: False"]
