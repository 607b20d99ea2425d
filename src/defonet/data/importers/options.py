"""Importer options read from conf/source/<name>.yaml, the one home of their values."""

from __future__ import annotations

from typing import ClassVar

from defonet.config import plain_mapping, spec_from_mapping


class SourceOptions:
    """Mixin for an importer's frozen options dataclass: `from_config` builds it strictly
    from a `source` node (every option required), `defaults` from the shipped YAML."""

    #: the conf/source option (`source=<SOURCE>`)
    SOURCE: ClassVar[str]
    #: keys of the source node that are not options (its name, input paths)
    NOT_OPTIONS: ClassVar[tuple[str, ...]]

    @classmethod
    def from_config(cls, source):
        values = {k: v for k, v in plain_mapping(source).items() if k not in cls.NOT_OPTIONS}
        return spec_from_mapping(cls, cls.normalised(values), "source")

    @classmethod
    def normalised(cls, values: dict) -> dict:
        """Hook for spellings the YAML allows besides the typed one."""
        return values

    @classmethod
    def defaults(cls):
        """The options conf/source/<SOURCE>.yaml sets (for calls that pass none)."""
        from defonet.config import compose

        cfg = compose("import_dataset", [f"source={cls.SOURCE}", "path=-", "out=-"])
        return cls.from_config(cfg.source)
