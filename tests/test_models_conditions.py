"""Condition encoders: layouts, round trips, fitted ranges, serialisation, out-of-range errors."""

from __future__ import annotations

import numpy as np
import pytest

from defonet.data.conditions import ConditionEncoder, build_encoder, untrained_levels
from defonet.data.dataset import ConditionField
from defonet.errors import ConfigError, UserError

FIELDS = [
    ConditionField("material", "categorical", categories=("plywood", "aluminium")),
    ConditionField("force_n", unit="N"),
    ConditionField("load_position_m", unit="m"),
]


def train_matrix():
    # material index, force (N), position (m): forces 61.8..110.8 N, positions 0.1..0.3 m
    return np.array([[0, 61.8, 0.1], [1, 110.8, 0.3], [0, 80.0, 0.2], [1, 61.8, 0.25]])


def test_continuous_is_min_max_of_train_split_plus_material_one_hot():
    enc = build_encoder("continuous", FIELDS, train_matrix())
    assert enc.dim == 2 + 1 + 1
    out = enc.encode(np.array([[1, 110.8, 0.1], [0, 86.3, 0.2]]))
    np.testing.assert_allclose(out[0], [0, 1, 1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(out[1], [1, 0, (86.3 - 61.8) / 49.0, 0.5], atol=1e-6)
    np.testing.assert_allclose(enc.decode(out), [[1, 110.8, 0.1], [0, 86.3, 0.2]], atol=1e-5)


def test_onehot_bins_and_round_trip_to_bin_centres():
    enc = build_encoder("onehot", FIELDS, train_matrix(), bins=4)
    assert enc.dim == 2 + 4 + 4
    out = enc.encode(np.array([[0, 61.8, 0.3]]))
    assert out.sum() == 3  # one hot per field
    np.testing.assert_array_equal(out[0, 2:6], [1, 0, 0, 0])  # lowest force bin
    np.testing.assert_array_equal(out[0, 6:10], [0, 0, 0, 1])  # the range's top is the last bin
    # Decoding gives the bin centre, within half a bin of the raw value.
    raw = np.array([[1, 75.0, 0.17]])
    back = enc.decode(enc.encode(raw))
    assert back[0, 0] == 1
    assert abs(back[0, 1] - 75.0) <= 49.0 / 4 / 2 + 1e-9
    assert abs(back[0, 2] - 0.17) <= 0.2 / 4 / 2 + 1e-9


def test_binary_uses_the_papers_bit_layout():
    enc = build_encoder("binary", FIELDS, train_matrix())
    # paper: 2 bits force, 7 bits position, 2 for the material
    assert enc.dim == 2 + 2 + 7
    out = enc.encode(np.array([[0, 110.8, 0.1]]))
    np.testing.assert_array_equal(out[0, 2:4], [1, 1])  # top force level = 0b11
    np.testing.assert_array_equal(out[0, 4:], np.zeros(7))  # lowest position = 0
    raw = np.array([[1, 70.0, 0.2]])
    back = enc.decode(enc.encode(raw))
    assert abs(back[0, 1] - 70.0) <= 49.0 / 4 / 2 + 1e-9
    assert abs(back[0, 2] - 0.2) <= 0.2 / 128 / 2 + 1e-9


def test_hat_shares_each_value_between_its_two_nearest_nodes_and_decodes_exactly():
    enc = build_encoder("hat", FIELDS, train_matrix(), bins=5)  # force nodes every 12.25 N
    assert enc.dim == 2 + 5 + 5
    out = enc.encode(np.array([[0, 61.8 + 0.25 * 12.25, 0.3]]))
    np.testing.assert_allclose(out[0, 2:7], [0.75, 0.25, 0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(out[0, 7:], [0, 0, 0, 0, 1], atol=1e-6)  # the range's top node
    raw = np.array([[1, 75.0, 0.17], [0, 110.8, 0.1], [1, 99.99, 0.2999]])
    encoded = enc.encode(raw)
    np.testing.assert_allclose(encoded[:, 2:7].sum(axis=1), 1.0, atol=1e-6)
    assert ((encoded[:, 2:7] > 0).sum(axis=1) <= 2).all()  # local: at most two nodes
    np.testing.assert_allclose(enc.decode(encoded), raw, atol=1e-5)  # no binning loss


def test_nodes_no_training_value_reaches_are_named():
    """A local encoding learns nothing at a gap in the training values (the generalisation
    scenario's unseen lengths): the nodes there must be reported, the others not."""
    fields = [ConditionField("length_m", unit="m")]
    domain = np.array([[0.8], [0.9], [1.0]])  # the encoder's range includes the test length
    train = np.array([[0.8], [1.0]])  # but training never sees 0.9
    hat = build_encoder("hat", fields, domain, bins=3)
    assert untrained_levels(hat, train) == ["length_m at 0.9 m"]
    assert untrained_levels(hat, domain) == []
    assert untrained_levels(build_encoder("hat", fields, domain, bins=2), train) == []
    onehot = build_encoder("onehot", fields, domain, bins=4)  # bins centred 0.825 .. 0.975
    assert untrained_levels(onehot, train) == ["length_m at 0.875 m", "length_m at 0.925 m"]
    assert untrained_levels(build_encoder("continuous", fields, domain), train) == []


def test_hat_needs_two_nodes():
    with pytest.raises(ConfigError, match="bins"):
        build_encoder("hat", FIELDS, train_matrix(), bins=1)


@pytest.mark.parametrize("kind", ["onehot", "binary", "continuous", "hat"])
def test_serialised_encoder_encodes_identically(kind):
    enc = build_encoder(kind, FIELDS, train_matrix(), bins=5)
    clone = ConditionEncoder.from_dict(enc.to_dict())
    raw = np.array([[0, 70.0, 0.12], [1, 100.0, 0.29]])
    np.testing.assert_array_equal(enc.encode(raw), clone.encode(raw))
    assert clone.dim == enc.dim


@pytest.mark.parametrize("kind", ["onehot", "binary", "continuous", "hat"])
@pytest.mark.parametrize("bad", [[0, 200.0, 0.2], [0, 80.0, -0.05], [2, 80.0, 0.2], [0.5, 80.0, 0.2]])
def test_out_of_range_is_an_error_not_a_clip(kind, bad):
    enc = build_encoder(kind, FIELDS, train_matrix())
    with pytest.raises(UserError) as info:
        enc.encode(np.array([bad]))
    assert "\n" not in str(info.value)


def test_named_conditions_accept_category_names():
    enc = build_encoder("continuous", FIELDS, train_matrix())
    by_name = enc.encode_named({"material": "aluminium", "force_n": 80.0, "load_position_m": 0.2})
    by_index = enc.encode(np.array([[1, 80.0, 0.2]]))
    np.testing.assert_array_equal(by_name, by_index)
    with pytest.raises(UserError, match="steel"):
        enc.encode_named({"material": "steel", "force_n": 80.0, "load_position_m": 0.2})


def test_unknown_kind_is_a_config_error():
    with pytest.raises(UserError, match="condition.kind"):
        build_encoder("gray", FIELDS, train_matrix())


def test_a_repeated_row_is_encoded_once_and_every_caller_gets_its_own_copy():
    """The encoder remembers its last row (a prediction encodes it twice): the same values
    come back, a caller writing into its array changes nothing for the next, and another row,
    a refit code or a bad value is encoded (or refused) afresh."""
    enc = build_encoder("hat", FIELDS, train_matrix(), bins=4)
    row = np.array([[1, 90.0, 0.2]])
    first = enc.encode(row)
    first[:] = -1.0
    second = enc.encode(row)
    assert np.all(second >= 0) and second.sum() == pytest.approx(3.0)  # three fields' weights
    other = enc.encode(np.array([[0, 70.0, 0.15]]))
    assert not np.array_equal(other, second)
    np.testing.assert_array_equal(enc.encode(row), second)
    enc.codes[1] = build_encoder("hat", FIELDS, train_matrix() * [1, 1.2, 1], bins=4).codes[1]
    assert not np.array_equal(enc.encode(row), second)  # force 90 N now sits elsewhere
    with pytest.raises(UserError):
        enc.encode(np.array([[1, 900.0, 0.2]]))
