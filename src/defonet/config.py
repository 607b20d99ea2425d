"""Hydra config composition for every entry point.

Entry scripts use Hydra's compose API instead of `@hydra.main`, so a bad override (an unknown
group, a wrong type) becomes one `ConfigError` line rather than Hydra's multi-line report, and
no `outputs/` folder is written for runs that never start; `defonet.entry` gives them Hydra's
standard flags (--help, --cfg, --info, -m) on top.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TypeVar

from omegaconf import DictConfig, OmegaConf

from defonet.errors import ConfigError, one_line

T = TypeVar("T")

#: The config library shipped beside the package (repo layout: <root>/conf, <root>/src/defonet).
CONF_DIR = Path(__file__).resolve().parents[2] / "conf"


def config_dir() -> Path:
    if not CONF_DIR.is_dir():
        raise ConfigError(f"config folder not found: {CONF_DIR}")
    return CONF_DIR


def compose(config_name: str, overrides: Sequence[str] = (), conf_dir: Path | None = None) -> DictConfig:
    """Compose `conf/<config_name>.yaml` with Hydra overrides, resolved; errors become
    `ConfigError`."""
    cfg = compose_unresolved(config_name, overrides, conf_dir)
    try:
        OmegaConf.resolve(cfg)
    except Exception as exc:
        raise ConfigError(f"config: {one_line(exc)}") from None
    return cfg


def compose_unresolved(config_name: str, overrides: Sequence[str] = (),
                       conf_dir: Path | None = None, with_hydra: bool = False) -> DictConfig:
    """The composed config before `${...}` interpolations resolve (what `--cfg job` prints);
    `with_hydra` adds Hydra's own node (`hydra.runtime.choices`: the option of each group)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    directory = str((conf_dir or config_dir()).resolve())
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=directory, version_base="1.3"):
            return hydra_compose(config_name=config_name, overrides=list(overrides),
                                 return_hydra_config=with_hydra)
    except Exception as exc:  # Hydra raises several types; all are user errors here.
        raise ConfigError(f"config: {_without_search_path(one_line(exc))}") from None
    finally:
        GlobalHydra.instance().clear()


def _without_search_path(message: str) -> str:
    """Hydra appends the whole config search path to "not found" errors; the culprit is before."""
    return message.split("Config search path", 1)[0].rstrip(" .\n") or message


def flatten(cfg: DictConfig | dict, prefix: str = "") -> dict[str, object]:
    """Flatten a nested config into dotted keys (for MLflow params)."""
    container = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg
    flat: dict[str, object] = {}
    for key, value in container.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(flatten(value, prefix=f"{name}."))
        else:
            flat[name] = value
    return flat


def require(condition: bool, message: str) -> None:
    """Raise a `ConfigError` with `message` unless `condition` holds."""
    if not condition:
        raise ConfigError(message)


class FromConfig:
    """Mixin for a frozen spec dataclass read from one config block (`CONFIG_KEY`, e.g.
    "loss"): `from_config(node)` builds it with `spec_from_mapping`."""

    CONFIG_KEY = ""

    @classmethod
    def from_config(cls, node: Mapping):
        return spec_from_mapping(cls, node, cls.CONFIG_KEY)


def plain_mapping(node: Mapping) -> dict:
    """A config node as a plain dict (mandatory `???` values stay as the string)."""
    if isinstance(node, DictConfig):
        return OmegaConf.to_container(node, resolve=False)
    return dict(node)


def spec_from_mapping(cls: type[T], values: Mapping, where: str, **fixed: object) -> T:
    """Build the frozen dataclass `cls` from a config node, strictly.

    The YAML is the one home of every default: each field must be in `values` (or given in
    `fixed`, for what the config does not hold, e.g. a dimension known from the data), no key
    may be unknown, and each value must have the field's type (an int where a float is due is
    fine). A mistake is one `ConfigError` naming `where.key`."""
    if isinstance(values, DictConfig):
        values = OmegaConf.to_container(values, resolve=True)
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    given = dict(values)
    unknown = sorted(set(given) - set(names))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; expected {sorted(set(names) - set(fixed))}")
    # A field with a dataclass default is not a config knob (e.g. a shard size): it may be absent.
    optional = {f.name for f in dataclasses.fields(cls)
                if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING}
    missing = [name for name in names if name not in given and name not in fixed
               and name not in optional]
    if missing:
        raise ConfigError(f"{where}: missing key(s) {missing} (the config must set them)")
    kwargs = {name: fixed[name] if name in fixed else _typed(given[name], hints[name], f"{where}.{name}")
              for name in names if name in fixed or name in given}
    return cls(**kwargs)


def _typed(value: object, hint: object, key: str) -> object:
    """`value` as the annotated type, or a ConfigError naming `key`."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        members = [a for a in args if a is not type(None)]
        for member in members[:-1]:  # the first type that fits; the last one names the error
            try:
                return _typed(value, member, key)
            except ConfigError:
                continue
        return _typed(value, members[-1], key)
    if origin is tuple:
        if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
            raise ConfigError(f"{key}={value!r} is not a list")
        return tuple(_typed(item, args[0], key) for item in value)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}={value!r} is not true or false")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}={value!r} is not an integer")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}={value!r} is not a number")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}={value!r} is not a string")
        return value
    return value
