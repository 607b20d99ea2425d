"""The standard Hydra command line for every entry script, over the compose API.

`@hydra.main` gives these flags but reports a user's mistake in several lines and writes an
`outputs/` folder for runs that never start. This layer gives the flags a Hydra user reaches for
first — `--help`, `--cfg job|hydra|all` (with `--package`, `--resolve`), `--info`, `-m` —
while a mistake stays one line and a non-zero exit (`defonet.errors.run_guarded`).

A run writes into a folder of its own, `run_dir` (conf/train.yaml: Hydra's run-dir convention,
`outputs/<experiment>/<date>/<time>`), which this layer reserves before the job starts: a second
run started in the same second gets `<time>-1`, and a run that stops before writing anything
leaves no folder behind. Folders named on the command line (`paths.model_dir=models/bridge`, as
the pipeline passes them) are used as they are.

Multirun (`-m`) expands the sweep overrides as Hydra's basic sweeper does (comma lists,
`range(...)`, `glob(...)` over a group's options) and runs the jobs one after another. Each job's
`run_dir` is `<sweep_dir>/<override_dirname>` (e.g. `multirun/bridge/<date>/<time>/seed=1`: Hydra's
sweep dir, with the swept overrides as the job's sub-folder, so a `-m` evaluation of the same
sweep finds each job's model by name); `<sweep_dir>/multirun.yaml` lists the jobs once all have
finished. An input folder that is such a sweep folder (`paths.model_dir=multirun/...` for
`evaluate.py -m`) gives each job the sub-folder of its name. A script whose config has no
`sweep_dir` (simulate, import_dataset) gives each job `<output folder>-multirun/<override_dirname>`.
"""

from __future__ import annotations

import argparse
import itertools
import logging
import os
import re
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from defonet.config import compose, compose_unresolved, config_dir
from defonet.errors import ConfigError, UserError, one_line

CFG_PARTS = ("job", "hydra", "all")
INFO_PARTS = ("all", "config", "defaults", "searchpath")


@dataclass(frozen=True)
class EntryPoint:
    """What the command line needs to know about one script `src/<program>.py`, whose root
    config is conf/<program>.yaml and whose module docstring is its help: the first paragraph
    the summary, the indented `python src/...` lines the examples."""

    #: program name in messages (`train`); also the root config's name
    program: str
    #: the script's module docstring
    doc: str
    #: dotted config keys naming folders the script writes; by default they lie in the run's
    #: own folder (`run_dir`), which is then reserved for the run
    output_keys: tuple[str, ...] = ()
    #: dotted config keys naming folders the script reads that a multirun of another script may
    #: have written: one naming a sweep folder gives each job the job folder of its name
    job_input_keys: tuple[str, ...] = ()
    #: groups a user adds with `+group=option` (absent from the root defaults list)
    appendable_groups: tuple[str, ...] = ()

    @property
    def config_name(self) -> str:
        return self.program

    @property
    def summary(self) -> str:
        return " ".join(self.doc.strip().split("\n\n", 1)[0].split())

    @property
    def examples(self) -> tuple[str, ...]:
        return tuple(line.strip() for line in self.doc.splitlines()
                     if line.startswith("    python src/"))

    def main(self, job_fn: Callable[[DictConfig], object]) -> Callable[..., int]:
        """The script's `main(argv=None)`: the standard flags, then `job_fn` per run."""

        def main(argv: Sequence[str] | None = None) -> int:
            run_entry(self, argv, job_fn)
            return 0

        return main

    def run(self, main: Callable[[], int]) -> None:
        """`if __name__ == "__main__"`: every failure one line, a non-zero exit."""
        from defonet.errors import run_guarded

        silence_third_party_tips()
        raise SystemExit(run_guarded(main, program=self.program))


#: Lightning's loggers that carry its `rank_zero_info` lines (which one depends on import order)
_LIGHTNING_INFO_LOGGERS = ("lightning.pytorch.utilities.rank_zero",
                           "lightning.fabric.utilities.rank_zero")


class _DropLitloggerTip(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return "try installing [litlogger]" not in record.getMessage()


class _DropInputExampleCheck(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return "Validating input example against model signature" not in record.getMessage()


def silence_third_party_tips() -> None:
    """Three lines third-party code prints on every training, none about this project nor
    actionable here: Lightning's advert for its cloud logger (we log to MLflow), torch's
    deprecation of `LeafSpec`, which Lightning's own `_pytree` still uses, and MLflow's note
    that it checks the logged model's input example (a failed check still raises). Matched by
    their text, so every other warning, ours and theirs, still shows."""
    import warnings

    warnings.filterwarnings("ignore", message=r"`isinstance\(treespec, LeafSpec\)` is deprecated",
                            category=FutureWarning)
    for name, drop in [*((n, _DropLitloggerTip) for n in _LIGHTNING_INFO_LOGGERS),
                       ("mlflow.pyfunc", _DropInputExampleCheck)]:
        logger = logging.getLogger(name)
        if not any(isinstance(f, drop) for f in logger.filters):
            logger.addFilter(drop())


@dataclass(frozen=True)
class EntryArgs:
    overrides: tuple[str, ...] = ()
    help: bool = False
    hydra_help: bool = False
    version: bool = False
    cfg: str | None = None
    package: str | None = None
    resolve: bool = False
    info: str | None = None
    multirun: bool = False


class _Parser(argparse.ArgumentParser):
    """argparse that reports a bad flag as one `UserError` line instead of usage + exit."""

    def error(self, message: str):  # noqa: D102 - argparse's hook
        raise UserError(f"{message} (see --help)")


def _parser(program: str) -> argparse.ArgumentParser:
    parser = _Parser(prog=program, add_help=False, allow_abbrev=False)
    parser.add_argument("-h", "--help", action="store_true")
    parser.add_argument("--hydra-help", action="store_true")
    parser.add_argument("--version", action="store_true")
    parser.add_argument("-c", "--cfg", choices=CFG_PARTS)
    parser.add_argument("-p", "--package")
    parser.add_argument("--resolve", action="store_true")
    parser.add_argument("-i", "--info", nargs="?", const="all", choices=INFO_PARTS)
    parser.add_argument("-m", "--multirun", action="store_true")
    parser.add_argument("-r", "--run", action="store_true")  # Hydra's default mode, accepted
    parser.add_argument("overrides", nargs="*")
    return parser


def parse_args(argv: Sequence[str], program: str) -> EntryArgs:
    """Flags and Hydra overrides from a command line (overrides keep their order)."""
    args = _parser(program).parse_args(list(argv))
    if args.multirun and args.run:
        raise UserError("--run and --multirun exclude each other")
    return EntryArgs(overrides=tuple(args.overrides), help=args.help, hydra_help=args.hydra_help,
                     version=args.version, cfg=args.cfg, package=args.package,
                     resolve=args.resolve, info=args.info, multirun=args.multirun)


# --- help -------------------------------------------------------------------------------------

def group_options(conf_dir: Path | None = None) -> dict[str, list[str]]:
    """Every config group in conf/ with its options (`model` → [compact, paper, slim])."""
    root = conf_dir or config_dir()
    groups: dict[str, list[str]] = {}
    for folder in sorted(p for p in root.rglob("*") if p.is_dir()):
        options = sorted(p.stem for p in folder.glob("*.yaml"))
        if options:
            groups[folder.relative_to(root).as_posix()] = options
    return groups


def _chosen_options(entry: EntryPoint, overrides: Sequence[str]) -> dict[str, str]:
    """The option each group of the root config gets with these overrides (Hydra's choices)."""
    full = compose_unresolved(entry.config_name, overrides, with_hydra=True)
    choices = OmegaConf.to_container(full.hydra.runtime.choices)
    return {group: str(option) for group, option in choices.items()
            if not group.startswith("hydra/") and group != "hydra"}


def help_text(entry: EntryPoint, overrides: Sequence[str] = ()) -> str:
    groups = group_options()
    chosen = _chosen_options(entry, overrides)
    lines = [f"usage: python src/{entry.program}.py [FLAGS] [HYDRA OVERRIDES ...]", "",
             entry.summary, "", "== Configuration groups (the default is starred) =="]
    for group, option in chosen.items():
        options = ", ".join(f"{o}*" if o == option else o for o in groups.get(group, [option]))
        lines.append(f"{group}: {options}")
    for group in entry.appendable_groups:
        lines.append(f"+{group}: {', '.join(groups.get(group, []))}  (add one with +{group}=NAME)")
    lines += ["", "Any value composes too, e.g. seed=1 or ++new.key=value."]
    lines += _where_it_writes(entry, overrides)
    lines += ["",
              "== Flags ==",
              "-h, --help            this help",
              "--hydra-help          what the Hydra flags do here",
              "-c, --cfg job|hydra|all  print the composed config and exit (with -p PACKAGE, --resolve)",
              "-i, --info [all|config|defaults|searchpath]  how the config was composed",
              "-m, --multirun        run every combination of comma lists, range(), glob()",
              "--version             the defonet and Hydra versions"]
    if entry.examples:
        lines += ["", "== Examples =="] + [f"  {example}" for example in entry.examples]
    return "\n".join(lines)


def _where_it_writes(entry: EntryPoint, overrides: Sequence[str]) -> list[str]:
    """The folders the script writes and reads, as configured (unresolved: `${run_dir}`)."""
    keys = (*entry.output_keys, *entry.job_input_keys)
    if not keys:
        return []
    cfg = compose_unresolved(entry.config_name, overrides)
    lines = ["", "== Folders =="]
    run_dir, sweep_dir = _raw_value(cfg, RUN_DIR_KEY), _raw_value(cfg, SWEEP_DIR_KEY)
    if run_dir is not None:
        lines.append(f"{RUN_DIR_KEY}: {run_dir}  (this run's own; <time>-1, -2 … when a run of "
                     "the same second holds it)")
    if sweep_dir is not None:
        lines.append(f"{SWEEP_DIR_KEY}: {sweep_dir}  (-m: each job in <{SWEEP_DIR_KEY}>/<its "
                     "overrides>)")
    for key in keys:
        role = "reads" if key in entry.job_input_keys else "writes"
        lines.append(f"{key}: {_raw_value(cfg, key)}  ({role})")
    return lines


def _raw_value(cfg: DictConfig, key: str) -> object:
    """`key`'s value as written in the config (`${run_dir}`, not what it resolves to)."""
    parent_key, _, leaf = key.rpartition(".")
    parent = OmegaConf.select(cfg, parent_key, default=None) if parent_key else cfg
    if not isinstance(parent, DictConfig) or leaf not in parent:
        return None
    return parent._get_node(leaf)._value()


def hydra_help_text(entry: EntryPoint) -> str:
    return "\n".join([
        f"{entry.program}: Hydra's command line over its compose API (defonet.entry).",
        "Overrides: key=value changes, +key=value adds, ++key=value adds or changes, ~key deletes;",
        "group=option picks a config group option (see --help).",
        "--cfg job prints this script's config, --cfg hydra Hydra's own, --cfg all both;",
        "-p PACKAGE prints one node of it (e.g. -p model); --resolve resolves ${...} first.",
        "--info prints the config search path and the option chosen in each group.",
        "-m expands comma lists (seed=0,1,2), range(0,3) and glob(*) (over a group's options) "
        "into jobs run one after another; each job writes into <sweep_dir>/<overrides>.",
        "A run writes into a folder of its own (run_dir, see --help) unless its output folders "
        "are named.",
        "Each run saves its composed config beside its outputs.",
    ])


# --- --cfg and --info --------------------------------------------------------------------------

def config_text(entry: EntryPoint, overrides: Sequence[str], part: str,
                package: str | None = None, resolve: bool = False) -> str:
    """What `--cfg part` prints: the job's config, Hydra's, or both, as YAML."""
    full = compose_unresolved(entry.config_name, overrides, with_hydra=True)
    OmegaConf.set_struct(full, False)
    hydra_node = full.pop("hydra")
    node: object = {"job": full, "hydra": OmegaConf.create({"hydra": hydra_node}),
                    "all": OmegaConf.merge(full, {"hydra": hydra_node})}[part]
    if package:
        node = OmegaConf.select(node, package, default=None)
        if node is None:
            raise ConfigError(f"--package: no config node '{package}' in the {part} config")
        if not isinstance(node, DictConfig):
            return f"{package}: {node}"
    if resolve:
        try:
            OmegaConf.resolve(node)
        except Exception as exc:
            raise ConfigError(f"config: {one_line(exc)}") from None
    header = f"# @package {package}\n" if package else ""
    return header + OmegaConf.to_yaml(node).rstrip("\n")


def info_text(entry: EntryPoint, overrides: Sequence[str], part: str) -> str:
    sections = []
    if part in ("all", "searchpath"):
        sections.append(f"== Config search path ==\nfile://{config_dir()} (defonet)\n"
                        "pkg://hydra.conf (hydra)")
    if part in ("all", "defaults"):
        chosen = _chosen_options(entry, overrides)
        sections.append("== Defaults (group: option) ==\n"
                        + "\n".join(f"{group}: {option}" for group, option in chosen.items()))
    if part in ("all", "config"):
        sections.append(f"== Config ==\nroot: conf/{entry.config_name}.yaml\noverrides: "
                        f"{' '.join(overrides) or '(none)'}\n"
                        + config_text(entry, overrides, "job"))
    return "\n\n".join(sections)


# --- multirun ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Job:
    number: int
    overrides: tuple[str, ...]
    #: the swept overrides alone, Hydra's `override_dirname` (`seed=1,loss.beta=0.9`)
    dirname: str


def expand_multirun(overrides: Sequence[str]) -> list[Job]:
    """One job per combination of the sweep overrides, as Hydra's basic sweeper orders them."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.core.override_parser.types import Glob, IntervalSweep

    try:
        parsed = OverridesParser.create().parse_overrides(list(overrides))
    except Exception as exc:
        raise ConfigError(f"config: {one_line(exc)}") from None
    groups = group_options()
    axes: list[list[str]] = []
    swept: list[bool] = []
    for override in parsed:
        key = override.get_key_element()
        if not override.is_sweep_override():
            axes.append([override.input_line])
            swept.append(False)
            continue
        value = override.value()
        if isinstance(value, IntervalSweep):
            raise ConfigError(f"{key}: interval() needs a sampler; sweep it with src/sweep.py")
        if isinstance(value, Glob):
            group = override.key_or_group
            if group not in groups:
                raise ConfigError(f"{key}: glob() sweeps a config group's options; "
                                  f"'{group}' is not a group")
            names = value.filter(groups[group])
            if not names:
                raise ConfigError(f"{key}: glob() matches no option of group '{group}'")
            axes.append([f"{key}={name}" for name in names])
        else:
            axes.append([f"{key}={text}" for text in override.sweep_string_iterator()])
        swept.append(True)
    jobs = []
    for number, combination in enumerate(itertools.product(*axes)):
        dirname = ",".join(o.lstrip("+~") for o, s in zip(combination, swept) if s)
        jobs.append(Job(number, tuple(combination), _safe_dirname(dirname) or f"job{number}"))
    return jobs


def _safe_dirname(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._=,+-]", "_", text)[:200]


# --- run folders -------------------------------------------------------------------------------

#: The config keys of a run's own folder and of a multirun's folder (conf/train.yaml).
RUN_DIR_KEY = "run_dir"
SWEEP_DIR_KEY = "sweep_dir"
#: The index a multirun writes into its sweep folder once every job has finished.
MULTIRUN_INDEX = "multirun.yaml"


def _given(overrides: Sequence[str], key: str) -> bool:
    """Whether the command line sets `key` itself (`key=…`, `+key=…`, `++key=…`)."""
    return any(o.lstrip("+").split("=", 1)[0] == key for o in overrides)


def _set(key: str, value: object) -> str:
    return f"++{key}='{value}'"


def _folder(cfg: DictConfig, key: str) -> Path | None:
    value = OmegaConf.select(cfg, key, default=None)
    return None if value is None or str(value) in ("", "???") else Path(str(value))


def _inside(path: Path, folder: Path) -> bool:
    path, folder = Path(os.path.abspath(path)), Path(os.path.abspath(folder))
    return path == folder or path.is_relative_to(folder)


def _writes_into(entry: EntryPoint, cfg: DictConfig, folder: Path) -> bool:
    """Whether one of the script's outputs lies in `folder` (none does when the command line
    names them, as the pipeline does)."""
    outputs = (_folder(cfg, key) for key in entry.output_keys)
    return any(out is not None and _inside(out, folder) for out in outputs)


@dataclass(frozen=True)
class Reserved:
    """A folder made for one run, with the parents made for it (innermost first)."""

    folder: Path
    made: tuple[Path, ...]

    def release_if_empty(self) -> None:
        """A run that stopped before writing leaves no folder behind."""
        for path in (self.folder, *self.made):
            try:
                path.rmdir()
            except OSError:  # not empty (something is in it): it and its parents stay
                return


def reserve_folder(template: Path, setting: str) -> Reserved:
    """Make `template`, or `<template>-1`, `-2` … when a run started in the same second (the
    templates name the second) holds it already; mkdir is atomic, so two runs never share one."""
    made = []
    parent = template.parent
    while not parent.exists():
        made.append(parent)
        parent = parent.parent
    try:
        template.parent.mkdir(parents=True, exist_ok=True)
        for number in itertools.count():
            candidate = template if number == 0 else template.with_name(f"{template.name}-{number}")
            try:
                candidate.mkdir()
            except FileExistsError:
                continue
            return Reserved(candidate, tuple(made))
    except OSError as exc:
        raise UserError(f"{setting}={template}: cannot make the run's folder "
                        f"({exc.strerror or one_line(exc)})") from None
    raise AssertionError("unreachable")  # pragma: no cover - count() never ends


def compose_run(entry: EntryPoint, overrides: Sequence[str]) -> tuple[DictConfig, Reserved | None]:
    """A single run's config; when its outputs go to its own folder (`run_dir`, not named on the
    command line), that folder is reserved for it first."""
    cfg = compose(entry.config_name, overrides)
    run_dir = _folder(cfg, RUN_DIR_KEY)
    if run_dir is None or _given(overrides, RUN_DIR_KEY) or not _writes_into(entry, cfg, run_dir):
        return cfg, None
    reserved = reserve_folder(run_dir, RUN_DIR_KEY)
    if reserved.folder != run_dir:
        cfg = compose(entry.config_name, [*overrides, _set(RUN_DIR_KEY, reserved.folder)])
    return cfg, reserved


# --- multirun jobs ------------------------------------------------------------------------------

def _sweep_folder(entry: EntryPoint, jobs: list[Job],
                  overrides: Sequence[str]) -> tuple[Path | None, Reserved | None]:
    """The multirun's folder (`sweep_dir`, its time taken once for all jobs), reserved when the
    jobs write into it; (None, None) for a config without one."""
    first = compose(entry.config_name, jobs[0].overrides)
    sweep = _folder(first, SWEEP_DIR_KEY)
    run_dir = _folder(first, RUN_DIR_KEY)
    if sweep is None or run_dir is None:
        return None, None
    if _given(overrides, SWEEP_DIR_KEY) or not _writes_into(entry, first, run_dir):
        return sweep, None
    reserved = reserve_folder(sweep, SWEEP_DIR_KEY)
    return reserved.folder, reserved


def _job_overrides(entry: EntryPoint, job: Job, sweep: Path | None) -> list[str]:
    """The job's overrides plus its own folder: `run_dir=<sweep>/<dirname>`, and for an input
    folder that is a sweep folder, that sweep's job of the same name. A config without a
    `sweep_dir` gets `<folder>-multirun/<dirname>` for each of its output folders instead."""
    extra = []
    if sweep is not None:
        extra.append(_set(RUN_DIR_KEY, sweep / job.dirname))
    base = compose(entry.config_name, [*job.overrides, *extra])
    if sweep is None:
        for key in entry.output_keys:
            folder = _folder(base, key)
            if folder is not None:
                extra.append(_set(key, f"{str(folder).rstrip('/')}-multirun/{job.dirname}"))
    for key in entry.job_input_keys:
        folder = _folder(base, key)
        if folder is None or not (folder / MULTIRUN_INDEX).is_file():
            continue
        if not (folder / job.dirname).is_dir():
            raise ConfigError(f"{key}={folder}: that multirun has no job {job.dirname} "
                              f"(its {MULTIRUN_INDEX} lists the jobs it ran)")
        extra.append(_set(key, folder / job.dirname))
    return [*job.overrides, *extra]


def _require_distinct_outputs(entry: EntryPoint, composed: list[tuple[Job, DictConfig]]) -> None:
    """Two jobs writing one folder would overwrite each other (a named output folder is the
    same for every job): refused before any job runs."""
    for key in entry.output_keys:
        seen: dict[str, Job] = {}
        for job, cfg in composed:
            folder = _folder(cfg, key)
            if folder is None:
                continue
            other = seen.setdefault(os.path.abspath(folder), job)
            if other is not job:
                raise ConfigError(f"{key}={folder}: jobs {other.number + 1} and {job.number + 1} "
                                  f"of the multirun would both write there; leave {key} out "
                                  f"(each job then writes into <{SWEEP_DIR_KEY}>/<its overrides>)")


def _multirun_root(entry: EntryPoint, jobs: list[Job], sweep: Path | None) -> Path | None:
    if sweep is not None:
        return sweep
    if not entry.output_keys:
        return None
    first = compose(entry.config_name, jobs[0].overrides)
    value = _folder(first, entry.output_keys[-1])
    return None if value is None else Path(f"{str(value).rstrip('/')}-multirun")


def _write_multirun_index(root: Path | None, entry: EntryPoint, jobs: list[Job],
                          overrides: Sequence[str]) -> None:
    """`<sweep folder>/multirun.yaml`: the command and every job's folder and overrides."""
    if root is None:
        return
    from defonet.outputs import write_text_atomic

    index = {"program": entry.program, "overrides": list(overrides),
             "jobs": [{"number": j.number, "dirname": j.dirname, "overrides": list(j.overrides)}
                      for j in jobs]}
    root.mkdir(parents=True, exist_ok=True)
    write_text_atomic(root / MULTIRUN_INDEX, OmegaConf.to_yaml(OmegaConf.create(index)))


def run_multirun(entry: EntryPoint, overrides: Sequence[str],
                 job_fn: Callable[[DictConfig], object]) -> list[object]:
    jobs = expand_multirun(overrides)
    sweep, reserved = _sweep_folder(entry, jobs, overrides)
    try:
        # Compose every job before running any, so a bad value in the last one costs no training.
        composed = [(job, compose(entry.config_name, _job_overrides(entry, job, sweep)))
                    for job in jobs]
        _require_distinct_outputs(entry, composed)
        results = []
        for job, cfg in composed:
            print(f"[multirun] job {job.number + 1}/{len(jobs)}: {' '.join(job.overrides)}",
                  file=sys.stderr, flush=True)
            try:
                results.append(job_fn(cfg))
            except UserError as exc:
                raise UserError(f"job {job.number + 1}/{len(jobs)} ({job.dirname}): "
                                f"{one_line(exc)}") from None
        # Written once every job has finished, so the index only ever lists finished work.
        root = _multirun_root(entry, jobs, sweep)
        _write_multirun_index(root, entry, jobs, overrides)
    except BaseException:
        if reserved is not None:
            reserved.release_if_empty()
        raise
    if root is not None:
        print(f"[multirun] {len(jobs)} jobs in {root} ({MULTIRUN_INDEX} lists them)",
              file=sys.stderr, flush=True)
    return results


# --- the whole command line --------------------------------------------------------------------

def run_entry(entry: EntryPoint, argv: Sequence[str] | None,
              job_fn: Callable[[DictConfig], object]) -> list[object]:
    """Handle the standard flags, else compose and run `job_fn` once (or per multirun job).

    Returns the job results (empty when a flag such as --help answered instead)."""
    args = parse_args(sys.argv[1:] if argv is None else argv, entry.program)
    if args.help:
        print(help_text(entry, args.overrides))
        return []
    if args.hydra_help:
        print(hydra_help_text(entry))
        return []
    if args.version:
        import hydra

        from defonet import __version__

        print(f"defonet {__version__} (Hydra {hydra.__version__})")
        return []
    if args.cfg:
        print(config_text(entry, args.overrides, args.cfg, args.package, args.resolve))
        return []
    if args.info:
        print(info_text(entry, args.overrides, args.info))
        return []
    if args.multirun:
        return run_multirun(entry, args.overrides, job_fn)
    cfg, reserved = compose_run(entry, args.overrides)
    try:
        return [job_fn(cfg)]
    except BaseException:
        if reserved is not None:
            reserved.release_if_empty()
        raise
