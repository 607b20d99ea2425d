"""Hydra config composition for every entry point.

Entry scripts use Hydra's compose API instead of `@hydra.main`, so a bad override (an unknown
group, a wrong type) becomes one `ConfigError` line rather than Hydra's multi-line report, and
no `outputs/` folder is written for runs that never start; `defonet.entry` gives them Hydra's
standard flags (--help, --cfg, --info, -m) on top.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from defonet.errors import ConfigError, one_line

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
