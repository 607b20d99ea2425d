"""The standard Hydra command line for every entry script, over the compose API.

`@hydra.main` gives these flags but reports a user's mistake in several lines and writes an
`outputs/` folder for runs that never start. This layer gives the flags a Hydra user reaches for
first — `--help`, `--cfg job|hydra|all` (with `--package`, `--resolve`), `--info`, `-m` —
while a mistake stays one line and a non-zero exit (`defonet.errors.run_guarded`).

Multirun (`-m`) expands the sweep overrides as Hydra's basic sweeper does (comma lists,
`range(...)`, `glob(...)` over a group's options) and runs the jobs one after another. Each job
writes where its single run would, with `-multirun/<override_dirname>` appended to the script's
output folders (e.g. `models/bridge-multirun/seed=1`), so jobs never overwrite each other nor
a pipeline output; `<folder>-multirun/multirun.yaml` lists the jobs once all have finished.
"""

from __future__ import annotations

import argparse
import itertools
import logging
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
    #: dotted config keys naming folders the script writes (or reads from its own earlier jobs):
    #: multirun gives each job its own copy of these
    output_keys: tuple[str, ...] = ()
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


def silence_third_party_tips() -> None:
    """Two lines third-party code prints on every training, neither about this project nor
    actionable here: Lightning's advert for its cloud logger (we log to MLflow), and torch's
    deprecation of `LeafSpec`, which Lightning's own `_pytree` still uses. Matched by their text,
    so every other warning, ours and theirs, still shows."""
    import warnings

    warnings.filterwarnings("ignore", message=r"`isinstance\(treespec, LeafSpec\)` is deprecated",
                            category=FutureWarning)
    for name in _LIGHTNING_INFO_LOGGERS:
        logger = logging.getLogger(name)
        if not any(isinstance(f, _DropLitloggerTip) for f in logger.filters):
            logger.addFilter(_DropLitloggerTip())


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
    lines += ["", "Any value composes too, e.g. seed=1 or ++new.key=value.", "",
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


def hydra_help_text(entry: EntryPoint) -> str:
    return "\n".join([
        f"{entry.program}: Hydra's command line over its compose API (defonet.entry).",
        "Overrides: key=value changes, +key=value adds, ++key=value adds or changes, ~key deletes;",
        "group=option picks a config group option (see --help).",
        "--cfg job prints this script's config, --cfg hydra Hydra's own, --cfg all both;",
        "-p PACKAGE prints one node of it (e.g. -p model); --resolve resolves ${...} first.",
        "--info prints the config search path and the option chosen in each group.",
        "-m expands comma lists (seed=0,1,2), range(0,3) and glob(*) (over a group's options) "
        "into jobs run one after another; each job writes to <output folder>-multirun/<overrides>.",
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


def _job_overrides(entry: EntryPoint, job: Job) -> list[str]:
    """The job's overrides plus its own output folders (`<folder>-multirun/<dirname>`)."""
    base = compose(entry.config_name, job.overrides)
    extra = []
    for key in entry.output_keys:
        value = OmegaConf.select(base, key, default=None)
        if value is None or str(value) in ("", "???"):
            continue
        folder = f"{str(value).rstrip('/')}-multirun/{job.dirname}"
        extra.append(f"++{key}='{folder}'")
    return [*job.overrides, *extra]


def _multirun_root(entry: EntryPoint, jobs: list[Job]) -> Path | None:
    if not entry.output_keys:
        return None
    first = compose(entry.config_name, jobs[0].overrides)
    value = OmegaConf.select(first, entry.output_keys[-1], default=None)
    return None if value in (None, "", "???") else Path(f"{str(value).rstrip('/')}-multirun")


def _write_multirun_index(root: Path | None, entry: EntryPoint, jobs: list[Job],
                          overrides: Sequence[str]) -> None:
    """`<folder>-multirun/multirun.yaml`: the command and every job's folder and overrides."""
    if root is None:
        return
    from defonet.outputs import write_text_atomic

    index = {"program": entry.program, "overrides": list(overrides),
             "jobs": [{"number": j.number, "dirname": j.dirname, "overrides": list(j.overrides)}
                      for j in jobs]}
    root.mkdir(parents=True, exist_ok=True)
    write_text_atomic(root / "multirun.yaml", OmegaConf.to_yaml(OmegaConf.create(index)))


def run_multirun(entry: EntryPoint, overrides: Sequence[str],
                 job_fn: Callable[[DictConfig], object]) -> list[object]:
    jobs = expand_multirun(overrides)
    # Compose every job before running any, so a bad value in the last one costs no training.
    composed = [(job, compose(entry.config_name, _job_overrides(entry, job))) for job in jobs]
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
    _write_multirun_index(_multirun_root(entry, jobs), entry, jobs, overrides)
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
    return [job_fn(compose(entry.config_name, args.overrides))]
