"""generator.pt: weights_only-safe round trip, identical predictions, refusals in one line."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from defonet.data.conditions import build_encoder
from defonet.data.dataset import ConditionField
from defonet.errors import UserError
from defonet.geometry.grid import GridSpec
from defonet.models.checkpoint import load_generator, save_generator
from defonet.models.generator import Generator, GeneratorSpec
from factories import tiny_model_cfg

FIELDS = [ConditionField("material", "categorical", categories=("plywood", "aluminium")),
          ConditionField("force_n", unit="N"), ConditionField("load_position_m", unit="m")]
GRID = GridSpec(16, (-0.05, -0.2, -0.2), 0.025)


def model_cfg(channels=(4, 8), tsdf_head=True) -> dict:
    return tiny_model_cfg(16, channels, tsdf_head)


def saved(tmp_path, channels=(4, 8), tsdf_head=True, seed=0):
    encoder = build_encoder("continuous", FIELDS, np.array([[0, 60.0, 0.1], [1, 110.0, 0.3]]))
    torch.manual_seed(seed)
    cfg = model_cfg(channels, tsdf_head)
    generator = Generator(GeneratorSpec.from_config(cfg, encoder.dim))
    path = tmp_path / "generator.pt"
    save_generator(path, generator, model_cfg=cfg, encoder=encoder, grid=GRID,
                   output_kind="tsdf" if tsdf_head else "occupancy", condition_fields=FIELDS,
                   extra={"epoch": 3})
    return path, generator, encoder


def inputs(n=2):
    rng = np.random.default_rng(1)
    return rng.random((n, 16, 16, 16)) > 0.8, np.array([[0, 80.0, 0.2], [1, 100.0, 0.15]])[:n]


@pytest.mark.parametrize("tsdf_head", [True, False])
def test_round_trip_gives_identical_predictions(tmp_path, tsdf_head):
    path, generator, encoder = saved(tmp_path, tsdf_head=tsdf_head)
    loaded = load_generator(path, expect_model="tiny", expect_grid=GRID)
    grids, raw = inputs()
    with torch.no_grad():
        out = generator.eval()(torch.from_numpy(grids.astype(np.float32)),
                               torch.from_numpy(encoder.encode(raw)))
    reference = out["tsdf"] if tsdf_head else torch.sigmoid(out["logits"])
    prediction = loaded.predict(grids, raw)
    assert prediction.dtype == np.float32 and prediction.shape == (2, 16, 16, 16)
    np.testing.assert_array_equal(prediction, reference.numpy())
    assert loaded.output_kind == ("tsdf" if tsdf_head else "occupancy")
    assert loaded.readout_kind == ("tsdf" if tsdf_head else "fraction")
    assert loaded.grid == GRID and loaded.model_name == "tiny"
    assert [f.name for f in loaded.condition_fields] == ["material", "force_n", "load_position_m"]
    assert loaded.n_parameters == sum(p.numel() for p in generator.parameters())
    assert loaded.extra["epoch"] == 3


def test_file_is_loadable_with_weights_only(tmp_path):
    path, _, _ = saved(tmp_path)
    payload = torch.load(path, weights_only=True)
    assert set(payload) == {"meta_json", "state_dict"}


def test_occupancy_thresholds_follow_the_output_kind(tmp_path):
    path, _, _ = saved(tmp_path, tsdf_head=True)
    loaded = load_generator(path)
    tsdf = np.array([-1.0, 0.2, 0.6, 2.0])
    np.testing.assert_array_equal(loaded.occupancy(tsdf), [True, True, False, False])
    path, _, _ = saved(tmp_path, tsdf_head=False)
    loaded = load_generator(path)
    np.testing.assert_array_equal(loaded.occupancy(np.array([0.2, 0.5, 0.9])), [False, True, True])


def test_encoder_travels_with_the_checkpoint(tmp_path):
    path, _, _ = saved(tmp_path)
    loaded = load_generator(path)
    grids, _ = inputs(1)
    with pytest.raises(UserError, match="force_n"):
        loaded.predict(grids, np.array([[0, 500.0, 0.2]]))  # outside the training range


def test_truncated_file_is_refused_in_one_line(tmp_path):
    path, _, _ = saved(tmp_path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(UserError) as info:
        load_generator(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_missing_file_is_refused(tmp_path):
    with pytest.raises(UserError, match="not found"):
        load_generator(tmp_path / "nope.pt")


def test_weights_of_another_size_are_refused(tmp_path):
    path, _, _ = saved(tmp_path, channels=(4, 8))
    other_dir = tmp_path / "other"
    other_dir.mkdir()
    other, _, _ = saved(other_dir, channels=(6, 8))
    # graft the bigger weights into the first file's description
    payload = torch.load(path, weights_only=True)
    payload["state_dict"] = torch.load(other, weights_only=True)["state_dict"]
    torch.save(payload, path)
    with pytest.raises(UserError, match="other size"):
        load_generator(path)


def test_other_model_or_grid_is_refused(tmp_path):
    path, _, _ = saved(tmp_path)
    with pytest.raises(UserError, match="compact"):
        load_generator(path, expect_model="compact")
    with pytest.raises(UserError, match="grid"):
        load_generator(path, expect_grid=GridSpec(32, GRID.origin_m, GRID.pitch_m))
    with pytest.raises(UserError, match="grid"):
        load_generator(path, expect_grid=GridSpec(16, GRID.origin_m, 0.03))


def test_input_of_the_wrong_size_is_refused(tmp_path):
    path, _, _ = saved(tmp_path)
    loaded = load_generator(path)
    with pytest.raises(UserError, match="shape"):
        loaded.predict(np.zeros((1, 8, 8, 8), bool), np.array([[0, 80.0, 0.2]]))


def test_save_is_atomic_no_temp_files_left(tmp_path):
    saved(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["generator.pt"]


def test_weights_digest_ignores_pickling_paths_and_metadata(tmp_path):
    from defonet.models.checkpoint import generator_weights_sha256, weights_sha256

    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    first, generator, _ = saved(tmp_path / "a")
    second, _, _ = saved(tmp_path / "b")  # same seed, same tensors, another folder
    digest = generator_weights_sha256(first)
    assert digest == generator_weights_sha256(second) == weights_sha256(generator.state_dict())
    # The same tensors in another key order and as a plain torch.save of another layout.
    state = generator.state_dict()
    shuffled = dict(reversed(list(state.items())))
    torch.save({"weights": shuffled}, tmp_path / "plain.pt")
    assert weights_sha256(torch.load(tmp_path / "plain.pt", weights_only=True)["weights"]) == digest
    # Other metadata (the calibration, the epoch) in the file: the weights' digest stays.
    raw = first.read_bytes()
    payload = torch.load(first, weights_only=True)
    payload["meta_json"] = payload["meta_json"].replace('"epoch": 3', '"epoch": 4')
    torch.save(payload, first)
    assert first.read_bytes() != raw and generator_weights_sha256(first) == digest


def test_one_changed_weight_changes_the_digest(tmp_path):
    from defonet.models.checkpoint import weights_sha256

    _, generator, _ = saved(tmp_path)
    state = {k: v.clone() for k, v in generator.state_dict().items()}
    digest = weights_sha256(state)
    name = sorted(state)[0]
    state[name].view(-1)[0] = torch.nextafter(state[name].view(-1)[0], torch.tensor(1e9))
    assert weights_sha256(state) != digest
    # A tensor renamed, or of another dtype with equal values, is another network too.
    renamed = {("x" + k if k == name else k): v for k, v in state.items()}
    assert weights_sha256(renamed) != weights_sha256(state)
    assert weights_sha256({**state, name: state[name].double()}) != weights_sha256(state)
