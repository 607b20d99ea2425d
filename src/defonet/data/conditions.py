"""Condition encoders: raw physical condition values → the vector the networks see.

A dataset stores raw values (`ConditionField`s: force in N, position in m, material index), so
the encoding is a training choice, not a data choice. Three encodings (paper §III, DESIGN §2):

- `onehot`: every continuous field discretised into `bins` equal bins over its training range,
  one-hot per field; categorical fields one-hot over their categories.
- `binary`: the paper's layout, the *binary representation* of the discretised value with a bit
  count per field (paper: 2 force, 7 position, 2 material), so 2**bits levels per field.
- `continuous`: min-max scaled physical values in [0, 1] (like the authors' code) plus a one-hot
  per categorical field.

The encoder is fitted on the training split only and serialised into the checkpoint, so a
prediction encodes exactly as training did. A value outside the fitted range is an error, never a
silent clip: the network has never seen it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from defonet.data.dataset import ConditionField
from defonet.errors import ConfigError, UserError

KINDS = ("onehot", "binary", "continuous")

#: The paper's bit layout for the `binary` encoding, by field name; others get DEFAULT_BITS.
PAPER_BITS = {"force_n": 2, "load_position_m": 7, "material": 2}
DEFAULT_BITS = 4
DEFAULT_BINS = 8

#: Relative slack on the fitted range, so float round-off at the edges is not "out of range".
_RANGE_SLACK = 1e-6


@dataclass(frozen=True)
class FieldCode:
    """How one raw field is encoded: its fitted range and the number of output dims."""

    field: ConditionField
    low: float = 0.0
    high: float = 0.0
    levels: int = 1  # bins (onehot), 2**bits (binary), categories (categorical); 1 = continuous
    width: int = 1  # output dims

    def to_dict(self) -> dict:
        return {"field": self.field.to_dict(), "low": self.low, "high": self.high,
                "levels": self.levels, "width": self.width}

    @classmethod
    def from_dict(cls, data: Mapping) -> FieldCode:
        return cls(ConditionField.from_dict(data["field"]), float(data["low"]),
                   float(data["high"]), int(data["levels"]), int(data["width"]))


@dataclass
class ConditionEncoder:
    kind: str
    codes: list[FieldCode] = field(default_factory=list)

    @property
    def dim(self) -> int:
        return int(sum(code.width for code in self.codes))

    @property
    def fields(self) -> list[ConditionField]:
        return [code.field for code in self.codes]

    # -- encoding -------------------------------------------------------------------------
    def encode(self, raw: np.ndarray) -> np.ndarray:
        """Raw (N, F) values (categorical = category index) → float32 (N, dim)."""
        raw = np.asarray(raw, dtype=np.float64)
        if raw.ndim == 1:
            raw = raw[None, :]
        if raw.ndim != 2 or raw.shape[1] != len(self.codes):
            raise UserError(
                f"condition has shape {raw.shape}, expected (N, {len(self.codes)}) for fields "
                f"{[c.field.name for c in self.codes]}"
            )
        if not np.all(np.isfinite(raw)):
            raise UserError("condition values must be finite numbers")
        blocks = [self._encode_field(code, raw[:, j]) for j, code in enumerate(self.codes)]
        if not blocks:
            return np.zeros((raw.shape[0], 0), dtype=np.float32)
        return np.concatenate(blocks, axis=1).astype(np.float32)

    def _encode_field(self, code: FieldCode, values: np.ndarray) -> np.ndarray:
        if code.field.kind == "categorical":
            index = _category_index(code, values)
            return _one_hot(index, code.levels)
        _check_range(code, values)
        unit = _unit_interval(code, values)
        if self.kind == "continuous":
            return unit[:, None]
        level = np.minimum(np.floor(unit * code.levels), code.levels - 1).astype(int)
        if self.kind == "onehot":
            return _one_hot(level, code.levels)
        return _bits(level, code.width)

    # -- decoding (nearest representable raw value; used to check round trips) ---------------
    def decode(self, encoded: np.ndarray) -> np.ndarray:
        encoded = np.asarray(encoded, dtype=np.float64).reshape(-1, self.dim)
        out = np.zeros((encoded.shape[0], len(self.codes)))
        start = 0
        for j, code in enumerate(self.codes):
            block = encoded[:, start:start + code.width]
            start += code.width
            if code.field.kind == "categorical":
                out[:, j] = np.argmax(block, axis=1)
            elif self.kind == "continuous":
                out[:, j] = code.low + block[:, 0] * (code.high - code.low)
            else:
                if self.kind == "onehot":
                    level = np.argmax(block, axis=1)
                else:
                    level = (block > 0.5).astype(int) @ (1 << np.arange(code.width)[::-1])
                centre = (level + 0.5) / code.levels
                out[:, j] = code.low + centre * (code.high - code.low)
        return out

    def encode_named(self, condition: Mapping[str, float | str]) -> np.ndarray:
        """One sample given as {field: value} (categories by name) → float32 (1, dim)."""
        return self.encode(raw_row(self.fields, condition)[None, :])

    # -- serialisation --------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {"kind": self.kind, "codes": [code.to_dict() for code in self.codes]}

    @classmethod
    def from_dict(cls, data: Mapping) -> ConditionEncoder:
        try:
            kind = str(data["kind"])
            codes = [FieldCode.from_dict(c) for c in data["codes"]]
        except (KeyError, TypeError, ValueError) as exc:
            raise UserError(f"condition encoder description is malformed: {exc!r}") from None
        if kind not in KINDS:
            raise UserError(f"unknown condition encoding {kind!r}; known: {list(KINDS)}")
        return cls(kind, codes)


def raw_row(fields: Sequence[ConditionField], condition: Mapping[str, float | str]) -> np.ndarray:
    """A {name: value} condition (categories by name or index) → raw float row."""
    row = []
    for spec in fields:
        if spec.name not in condition:
            raise UserError(f"condition lacks field {spec.name!r} (needs {[f.name for f in fields]})")
        value = condition[spec.name]
        if spec.kind == "categorical" and isinstance(value, str):
            if value not in spec.categories:
                raise UserError(f"{spec.name}={value!r} is not one of {list(spec.categories)}")
            value = spec.categories.index(value)
        row.append(float(value))
    return np.asarray(row, dtype=np.float64)


def build_encoder(
    kind: str,
    fields: Sequence[ConditionField],
    train_matrix: np.ndarray,
    bins: int | None = None,
    bits: Mapping[str, int] | None = None,
) -> ConditionEncoder:
    """Fit an encoder of `kind` on the training split's raw condition matrix (N, F)."""
    if kind not in KINDS:
        raise ConfigError(f"condition.kind={kind!r} is not one of {list(KINDS)}")
    train_matrix = np.asarray(train_matrix, dtype=np.float64).reshape(-1, len(fields))
    if train_matrix.shape[0] == 0:
        raise UserError("cannot fit a condition encoder on an empty training split")
    bins = DEFAULT_BINS if bins is None else int(bins)
    if bins < 1:
        raise ConfigError(f"condition.bins must be >= 1, got {bins}")
    bit_counts = dict(PAPER_BITS)
    bit_counts.update(dict(bits or {}))
    codes = [
        _fit_field(kind, spec, train_matrix[:, j], bins, bit_counts)
        for j, spec in enumerate(fields)
    ]
    return ConditionEncoder(kind, codes)


def _fit_field(kind, spec: ConditionField, column: np.ndarray, bins: int, bit_counts) -> FieldCode:
    if spec.kind == "categorical":
        count = len(spec.categories)
        if count == 0:
            raise UserError(f"categorical condition field {spec.name!r} has no categories")
        return FieldCode(spec, 0.0, float(count - 1), count, count)
    low, high = float(column.min()), float(column.max())
    if kind == "continuous":
        return FieldCode(spec, low, high, 1, 1)
    if kind == "onehot":
        levels = bins if high > low else 1
        return FieldCode(spec, low, high, levels, levels)
    width = int(bit_counts.get(spec.name, DEFAULT_BITS))
    if width < 1:
        raise ConfigError(f"condition.bits.{spec.name} must be >= 1, got {width}")
    return FieldCode(spec, low, high, 2**width, width)


def _check_range(code: FieldCode, values: np.ndarray) -> None:
    slack = _RANGE_SLACK * max(abs(code.high - code.low), abs(code.high), 1e-12)
    bad = (values < code.low - slack) | (values > code.high + slack)
    if np.any(bad):
        value = float(values[np.argmax(bad)])
        raise UserError(
            f"condition {code.field.name}={value:g} {code.field.unit}".rstrip()
            + f" is outside the training range [{code.low:g}, {code.high:g}]"
        )


def _unit_interval(code: FieldCode, values: np.ndarray) -> np.ndarray:
    span = code.high - code.low
    if span <= 0:
        return np.zeros_like(values)
    return np.clip((values - code.low) / span, 0.0, 1.0)


def _category_index(code: FieldCode, values: np.ndarray) -> np.ndarray:
    index = np.rint(values).astype(int)
    bad = (np.abs(values - index) > 1e-6) | (index < 0) | (index >= code.levels)
    if np.any(bad):
        raise UserError(
            f"condition {code.field.name}: index {values[np.argmax(bad)]:g} is not one of "
            f"0..{code.levels - 1} ({list(code.field.categories)})"
        )
    return index


def _one_hot(index: np.ndarray, count: int) -> np.ndarray:
    out = np.zeros((index.shape[0], count))
    out[np.arange(index.shape[0]), index] = 1.0
    return out


def _bits(level: np.ndarray, width: int) -> np.ndarray:
    """Most significant bit first."""
    shifts = np.arange(width)[::-1]
    return ((level[:, None] >> shifts[None, :]) & 1).astype(np.float64)

