"""Condition encoders: raw physical condition values → the vector the networks see.

A dataset stores raw values (`ConditionField`s: force in N, position in m, material index), so
the encoding is a training choice, not a data choice. Four encodings (paper §III, docs/architecture.md):

- `onehot`: every continuous field discretised into `bins` equal bins over its training range,
  one-hot per field; categorical fields one-hot over their categories.
- `binary`: the paper's layout, the *binary representation* of the discretised value with a bit
  count per field (paper: 2 force, 7 position, 2 material), so 2**bits levels per field.
- `continuous`: min-max scaled physical values in [0, 1] (like the authors' code) plus a one-hot
  per categorical field.
- `hat` (the default): a one-hot without the binning: `bins` hat functions (linear B-splines)
  on evenly spaced nodes over the training range, so a value is shared linearly between its two
  nearest nodes and decodes exactly. Each node gets its own weights in every layer that reads
  the condition, a lookup table the network interpolates, so a response that is not monotone in
  the value (a plank's sag peaks at mid-span) is easy to learn; a min-max scalar enters every
  layer linearly. Unlike `onehot` it does not quantise (8 bins of the bridge's 20-300 N are 35 N
  wide, about half a voxel of sag each).

Bridge, 12-epoch CPU trainings (`profile=cpu`, 2 seeds), test max-deflection error and
verdicts on the 12 unseen depth PNGs of benchmarks/check_predict_unseen.py: `continuous`
0.32 voxel (one seed), 11/12 (10/12 in its `make repro` run); `onehot` (8 bins) 0.18 / 0.21,
11/12 and 9/12 (binned forces); `hat` with 8 nodes 0.19 / 0.23, 12/12 and 11/12; with 16
nodes 0.14 / 0.16, 12/12 both (its `make repro` run: 0.14, 12/12). A hidden layer in the
decoder's FiLM (continuous input, 32 units) did not help (0.36): the encoding, not the depth
of the condition path, was what held the model back.

The local encodings (`onehot`, `hat`) cannot interpolate across a gap in the training values:
a bin or node that no training sample reaches keeps its initial weights. `untrained_levels`
finds them (training warns), and the generalisation experiment, whose test lengths are such a
gap, uses `continuous`.

An encoder may encode some fields differently from its `kind` (`condition.kinds`, field name →
kind): the planks experiment keeps `hat` for the load and its position and encodes the plank's
modulus and thickness `continuous`, as its held-out bands of both are such gaps. A field whose
`ConditionField.scale` is "log" is encoded on log(value) (its fitted range and every range
message stay in physical units).

The encoder is fitted on the dataset's condition domain (the data module passes every split:
conditions are inputs a user chooses, not labels) and serialised into the checkpoint, so a
prediction encodes exactly as training did. A value outside the fitted range is an error, never a
silent clip: the network has never seen it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from defonet.data.dataset import ConditionField
from defonet.errors import ConfigError, UserError

KINDS = ("onehot", "binary", "continuous", "hat")
#: How a continuous field's values map onto its range (ConditionField.scale).
SCALES = ("linear", "log")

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
    levels: int = 1  # bins (onehot), 2**bits (binary), nodes (hat), categories; 1 = continuous
    width: int = 1  # output dims
    #: this field's own encoding ("" = the encoder's kind)
    kind: str = ""

    def to_dict(self) -> dict:
        out = {"field": self.field.to_dict(), "low": self.low, "high": self.high,
               "levels": self.levels, "width": self.width}
        if self.kind:  # absent when the encoder's kind applies: older checkpoints read alike
            out["kind"] = self.kind
        return out

    @classmethod
    def from_dict(cls, data: Mapping) -> FieldCode:
        kind = str(data.get("kind", ""))
        if kind and kind not in KINDS:
            raise UserError(f"unknown condition encoding {kind!r} for field "
                            f"{data['field'].get('name')!r}; known: {list(KINDS)}")
        return cls(ConditionField.from_dict(data["field"]), float(data["low"]),
                   float(data["high"]), int(data["levels"]), int(data["width"]), kind)


@dataclass
class ConditionEncoder:
    kind: str
    codes: list[FieldCode] = field(default_factory=list)
    #: the last (raw, encoded) pair: a prediction encodes its row twice, to check the range
    #: before the depth work and again for the network (~0.25 ms each, two dozen tiny numpy
    #: calls), and this keeps that to once
    _last: tuple[tuple, np.ndarray] | None = field(default=None, init=False, repr=False,
                                                   compare=False)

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
        key = (self.kind, tuple(self.codes), raw.shape, raw.tobytes())
        if self._last is not None and self._last[0] == key:
            return self._last[1].copy()
        if not np.all(np.isfinite(raw)):
            raise UserError("condition values must be finite numbers")
        blocks = [self._encode_field(code, raw[:, j]) for j, code in enumerate(self.codes)]
        if not blocks:
            return np.zeros((raw.shape[0], 0), dtype=np.float32)
        encoded = np.concatenate(blocks, axis=1).astype(np.float32)
        self._last = (key, encoded)
        return encoded.copy()

    def kind_of(self, code: FieldCode) -> str:
        """The encoding of one field: its own, else the encoder's."""
        return code.kind or self.kind

    def _encode_field(self, code: FieldCode, values: np.ndarray) -> np.ndarray:
        if code.field.kind == "categorical":
            index = _category_index(code, values)
            return _one_hot(index, code.levels)
        _check_range(code, values)
        unit = _unit_interval(code, values)
        kind = self.kind_of(code)
        if kind == "continuous":
            return unit[:, None]
        if kind == "hat":
            return _hat_weights(unit, code.levels)
        level = np.minimum(np.floor(unit * code.levels), code.levels - 1).astype(int)
        if kind == "onehot":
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
            kind = self.kind_of(code)
            if code.field.kind == "categorical":
                out[:, j] = np.argmax(block, axis=1)
            elif kind == "continuous":
                out[:, j] = _from_unit(code, block[:, 0])
            elif kind == "hat":
                out[:, j] = _from_unit(code, block @ level_positions(kind, code.levels))
            else:
                if kind == "onehot":
                    level = np.argmax(block, axis=1)
                else:
                    level = (block > 0.5).astype(int) @ (1 << np.arange(code.width)[::-1])
                out[:, j] = _from_unit(code, level_positions(kind, code.levels)[level])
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


def level_positions(kind: str, levels: int) -> np.ndarray:
    """Where each level of a discretised field sits on its unit range: the nodes of `hat`
    (both ends included), the bin centres of `onehot` and `binary`."""
    if kind == "hat":
        return np.linspace(0.0, 1.0, levels) if levels > 1 else np.zeros(1)
    return (np.arange(levels) + 0.5) / levels


def untrained_levels(encoder: ConditionEncoder, train_matrix: np.ndarray) -> list[str]:
    """The `onehot` bins and `hat` nodes that no row of `train_matrix` gives any weight, as
    "field at value unit" strings (bin centres for onehot). Their weights never get a gradient,
    so a condition that falls on one is predicted from the initial weights."""
    local = ("onehot", "hat")
    if not any(encoder.kind_of(code) in local for code in encoder.codes):
        return []
    encoded = encoder.encode(np.asarray(train_matrix, dtype=np.float64))
    untouched = []
    start = 0
    for code in encoder.codes:
        block = encoded[:, start:start + code.width]
        start += code.width
        kind = encoder.kind_of(code)
        if code.field.kind == "categorical" or code.levels < 2 or kind not in local:
            continue
        positions = level_positions(kind, code.levels)
        for level in np.flatnonzero(block.sum(axis=0) == 0):
            value = float(_from_unit(code, positions[level:level + 1])[0])
            untouched.append(f"{code.field.name} at {value:.4g} {code.field.unit}".rstrip())
    return untouched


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
    kinds: Mapping[str, str] | None = None,
) -> ConditionEncoder:
    """Fit an encoder of `kind` on a raw condition matrix (N, F): its ranges and levels.
    `kinds` gives single fields (by name) another encoding than `kind`."""
    if kind not in KINDS:
        raise ConfigError(f"condition.kind={kind!r} is not one of {list(KINDS)}")
    kinds = dict(kinds or {})
    names = [spec.name for spec in fields]
    for name, field_kind in kinds.items():
        if name not in names:
            raise ConfigError(f"condition.kinds.{name}: the dataset has no condition field "
                              f"{name!r} (its fields: {names})")
        if field_kind not in KINDS:
            raise ConfigError(f"condition.kinds.{name}={field_kind!r} is not one of "
                              f"{list(KINDS)}")
    train_matrix = np.asarray(train_matrix, dtype=np.float64).reshape(-1, len(fields))
    if train_matrix.shape[0] == 0:
        raise UserError("cannot fit a condition encoder on an empty training split")
    bins = DEFAULT_BINS if bins is None else int(bins)
    if bins < 1:
        raise ConfigError(f"condition.bins must be >= 1, got {bins}")
    bit_counts = dict(PAPER_BITS)
    bit_counts.update(dict(bits or {}))
    codes = []
    for j, spec in enumerate(fields):
        code = _fit_field(kinds.get(spec.name, kind), spec, train_matrix[:, j], bins, bit_counts)
        if spec.name in kinds and kinds[spec.name] != kind and spec.kind != "categorical":
            code = replace(code, kind=kinds[spec.name])
        codes.append(code)
    return ConditionEncoder(kind, codes)


def _fit_field(kind, spec: ConditionField, column: np.ndarray, bins: int, bit_counts) -> FieldCode:
    if spec.kind == "categorical":
        count = len(spec.categories)
        if count == 0:
            raise UserError(f"categorical condition field {spec.name!r} has no categories")
        return FieldCode(spec, 0.0, float(count - 1), count, count)
    low, high = float(column.min()), float(column.max())
    if spec.scale not in SCALES:
        raise UserError(f"condition field {spec.name!r}: scale {spec.scale!r} is not one of "
                        f"{list(SCALES)}")
    if spec.scale == "log" and not low > 0:
        raise UserError(f"condition field {spec.name!r} is on a log scale but holds "
                        f"{low:g}: its values must be positive")
    if kind == "continuous":
        return FieldCode(spec, low, high, 1, 1)
    if kind == "onehot":
        levels = bins if high > low else 1
        return FieldCode(spec, low, high, levels, levels)
    if kind == "hat":
        if bins < 2 and high > low:
            raise ConfigError(f"condition.bins must be >= 2 for kind=hat (its nodes), got {bins}")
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
    if code.field.scale == "log":  # values are in range (checked), so positive
        low = math.log(code.low)
        return np.clip((np.log(values) - low) / (math.log(code.high) - low), 0.0, 1.0)
    return np.clip((values - code.low) / span, 0.0, 1.0)


def _from_unit(code: FieldCode, unit: np.ndarray) -> np.ndarray:
    """The raw value at `unit` of the field's (linear or log) range: `_unit_interval`'s inverse."""
    unit = np.asarray(unit, dtype=np.float64)
    if code.field.scale == "log" and code.high > code.low:
        return np.exp(math.log(code.low) + unit * (math.log(code.high) - math.log(code.low)))
    return code.low + unit * (code.high - code.low)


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


def _hat_weights(unit: np.ndarray, nodes: int) -> np.ndarray:
    """Weights of `nodes` hat functions on [0, 1] at `unit`: two neighbours share 1 linearly."""
    if nodes == 1:
        return np.ones((unit.shape[0], 1))
    position = unit * (nodes - 1)
    left = np.minimum(np.floor(position).astype(int), nodes - 2)
    right_weight = position - left
    out = np.zeros((unit.shape[0], nodes))
    rows = np.arange(unit.shape[0])
    out[rows, left] = 1.0 - right_weight
    out[rows, left + 1] = right_weight
    return out


def _bits(level: np.ndarray, width: int) -> np.ndarray:
    """Most significant bit first."""
    shifts = np.arange(width)[::-1]
    return ((level[:, None] >> shifts[None, :]) & 1).astype(np.float64)

