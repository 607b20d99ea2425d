"""Predictor: depth image + material + load → deformed grid, max deflection, verdict."""

from __future__ import annotations

import json
from unittest.mock import ANY

import numpy as np
import pytest

from defonet.errors import UserError
from defonet.geometry.depth import partial_view_occupancy, render_depth
from defonet.physics.loads import robot_weight_n
from defonet.planning.safety import assess
from defonet.predictor import Predictor, observed_top_heights_m
from predictor_support import (
    MATERIALS,
    FemOracle,
    bridge,
    bridge_grid,
    camera,
    fem_truth,
    roi,
    tiny_checkpoint,
    write_view,
)


@pytest.fixture(scope="module")
def view(tmp_path_factory):
    return write_view(tmp_path_factory.mktemp("view"))


@pytest.mark.parametrize("material, payload_kg", [("plywood", 0.0), ("plywood", 5.0),
                                                  ("aluminium", 5.0)])
def test_verdict_and_deflection_match_the_fem(view, material, payload_kg):
    """Through the PNG path, the sag read against the observed surface equals the FEM's."""
    png, cam_yaml = view
    predictor = Predictor(FemOracle())
    result = predictor.predict(png, cam_yaml, material=material, payload_kg=payload_kg,
                               load_position_m=0.3, roi=roi())
    fem_m, _ = fem_truth(material, robot_weight_n(payload_kg), 0.3)
    assert result.verdict.safe == assess(fem_m).safe
    # TSDF readout + mm-quantised depth: within 5 % of a voxel (2.5 mm here)
    assert result.max_deflection_m == pytest.approx(fem_m, abs=0.05 * predictor.grid.pitch_m)
    assert result.max_deflection_voxels == pytest.approx(result.max_deflection_m
                                                         / predictor.grid.pitch_m)
    assert 0.2 < result.x_m < 0.4  # the sag peaks near the load at 0.3 m
    assert set(result.timings_ms) >= {"depth_to_grid", "network", "readout", "total"}


def test_only_loaded_plywood_is_unsafe(view):
    png, cam_yaml = view
    predictor = Predictor(FemOracle())
    unsafe = {
        (m, p) for m in MATERIALS for p in (0.0, 5.0)
        if not predictor.predict(png, cam_yaml, material=m, payload_kg=p, load_position_m=0.3,
                                 roi=roi()).verdict.safe
    }
    assert unsafe == {("plywood", 5.0)}


def test_input_grid_is_the_dataset_depth_path(tmp_path):
    """An in-memory depth array in metres gives exactly the dataset's synthetic input grid."""
    predictor = Predictor(FemOracle())
    cam = camera()
    mesh = bridge().undeformed_mesh()
    depth = render_depth(mesh, cam)
    grid = predictor.grid
    expected = partial_view_occupancy(mesh, cam, grid, None, *roi())
    got, _ = predictor.depth_to_grid(depth, cam, roi())
    assert np.array_equal(got, expected)
    # the .npy loader path (metres) gives the same grid
    np.save(tmp_path / "d.npy", depth)
    depth_npy, _ = predictor.read_depth(tmp_path / "d.npy", cam)
    assert np.array_equal(predictor.depth_to_grid(depth_npy, cam, roi())[0], expected)


def test_observed_top_is_the_undeformed_surface():
    """Per column, the highest seen point is the plank's top face at z = 0 (scene frame)."""
    predictor = Predictor(FemOracle())
    cam = camera()
    depth = render_depth(bridge().undeformed_mesh(), cam)
    _, points = predictor.depth_to_grid(depth, cam, roi())
    top = observed_top_heights_m(points, predictor.grid)
    seen = np.isfinite(top)
    assert seen.sum() > 20
    # the 1e-3-voxel nudge along the rays moves the seen top by < 1e-4 m
    assert np.allclose(top[seen], 0.0, atol=1e-4)


def test_force_comes_from_the_payload_or_is_given():
    predictor = Predictor(FemOracle())
    assert predictor.force_n(None, 5.0) == pytest.approx(robot_weight_n(5.0))
    assert predictor.force_n(80.0, None) == 80.0
    # foam models are trained on one wheel's load: the payload converts per wheel kind
    from defonet.physics.loads import wheel_force_n

    castor, side = predictor.force_n(None, 5.0, "castor"), predictor.force_n(None, 5.0, "side")
    assert castor == pytest.approx(wheel_force_n("castor", 5.0)) and castor < side
    with pytest.raises(UserError, match="exactly one"):
        predictor.force_n(80.0, 5.0)


def test_real_checkpoint_predicts_on_its_grid(tmp_path, view):
    png, cam_yaml = view
    path = tiny_checkpoint(tmp_path / "generator.pt")
    predictor = Predictor.from_checkpoint(path)
    assert predictor.loaded.model_name == "tiny"
    result = predictor.predict(png, cam_yaml, material="plywood", payload_kg=5.0,
                               load_position_m=0.3, roi=roi())
    assert result.output.shape == predictor.grid.shape
    assert result.input_occupancy.any()
    assert result.verdict.safe == (np.isfinite(result.max_deflection_m)
                                   and result.max_deflection_m < result.verdict.clearance_m)
    json.dumps(result.to_dict(), allow_nan=False)
    raw = predictor.raw_conditions(result.condition)
    assert raw[0, 0] == MATERIALS.index("plywood")  # material by name → category index


@pytest.mark.parametrize("kwargs, culprit", [
    (dict(material="plywood", payload_kg=20.0, load_position_m=0.3), "force_n"),
    (dict(material="plywood", payload_kg=5.0, load_position_m=0.58), "load_position_m"),
    (dict(material="balsa", payload_kg=5.0, load_position_m=0.3), "balsa"),
    (dict(material="plywood", payload_kg=5.0), "load_position_m"),
    (dict(material="plywood", payload_kg=-1.0, load_position_m=0.3), "payload_kg"),
])
def test_bad_conditions_are_one_line_user_errors(view, kwargs, culprit):
    png, cam_yaml = view
    oracle = FemOracle()
    with pytest.raises(UserError, match=culprit) as info:
        Predictor(oracle).predict(png, cam_yaml, roi=roi(), **kwargs)
    assert "\n" not in str(info.value)
    assert oracle.calls == 0  # refused before any network time is spent


def test_checkpoint_of_another_grid_is_refused(tmp_path):
    path = tiny_checkpoint(tmp_path / "generator.pt")
    other = bridge_grid()
    other = type(other)(other.resolution, other.origin_m, other.pitch_m * 2)
    with pytest.raises(UserError, match="grid"):
        Predictor.from_checkpoint(path, expect_grid=other)
    with pytest.raises(UserError, match="paper"):
        Predictor.from_checkpoint(path, expect_model="paper")
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(UserError, match="truncated"):
        Predictor.from_checkpoint(truncated)


def test_roi_that_misses_the_body_is_a_user_error(view):
    png, cam_yaml = view
    with pytest.raises(UserError, match="roi"):
        Predictor(FemOracle()).predict(png, cam_yaml, material="plywood", payload_kg=0.0,
                                       load_position_m=0.3, roi=((2, 2, 2), (3, 3, 3)))


def test_surface_mesh_encloses_the_predicted_voxels(view):
    png, cam_yaml = view
    result = Predictor(FemOracle()).predict(png, cam_yaml, material="plywood", payload_kg=5.0,
                                            load_position_m=0.3, roi=roi())
    mesh = result.surface_mesh()
    assert mesh.is_watertight and mesh.volume > 0
    grid = result.grid
    occupied = np.argwhere(result.occupancy)
    lower = grid.to_metres(occupied.min(axis=0))
    upper = grid.to_metres(occupied.max(axis=0) + 1)
    assert np.all(mesh.bounds[0] >= lower - 1e-6) and np.all(mesh.bounds[1] <= upper + 1e-6)
    assert mesh.volume <= result.occupancy.sum() * grid.pitch_m**3


def test_bf16_precision_stays_close_to_fp32(tmp_path, view):
    png, cam_yaml = view
    path = tiny_checkpoint(tmp_path / "generator.pt")
    kwargs = dict(material="plywood", payload_kg=5.0, load_position_m=0.3, roi=roi())
    fp32 = Predictor.from_checkpoint(path, precision="fp32").predict(png, cam_yaml, **kwargs)
    bf16 = Predictor.from_checkpoint(path, precision="bf16").predict(png, cam_yaml, **kwargs)
    # bf16 keeps 8 mantissa bits: the TSDF (|values| <= 3.3 voxels) moves by well under 0.1
    assert np.abs(bf16.output - fp32.output).max() < 0.1
    assert bf16.output.dtype == np.float32
    with pytest.raises(UserError, match="precision"):
        Predictor.from_checkpoint(path, precision="fp8")


class FakeClock:
    """perf_counter stand-in: time moves only when a fake network call says it took some."""

    def __init__(self):
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


def fake_network(clock: FakeClock, cost_s: dict, log: list):
    def run(precision):
        log.append(precision)
        clock.now_s += cost_s[precision]

    return run


def test_probe_alternates_the_precisions_a_fixed_number_of_rounds():
    from defonet.precision import PROBE_CALLS, probe

    clock, log = FakeClock(), []
    result = probe(fake_network(clock, {"fp32": 0.010, "bf16": 0.008}, log), clock=clock)
    # a warm-up of each, then PROBE_CALLS rounds of one call each, the order flipped per round
    rounds = [["fp32", "bf16"] if i % 2 == 0 else ["bf16", "fp32"] for i in range(PROBE_CALLS)]
    assert log == ["fp32", "bf16"] + [p for pair in rounds for p in pair]
    assert result.calls == {"fp32": PROBE_CALLS, "bf16": PROBE_CALLS} and result.settled
    assert result.best_ms == pytest.approx({"fp32": 10.0, "bf16": 8.0})
    assert result.choice == "bf16"


@pytest.mark.parametrize("cost_s, rounds", [
    # 2 s deadline: warm-ups end at 0.6 s, rounds at 1.2, 1.8 and 2.4 s, the last past it
    (0.3, 3),
    (0.7, 1),  # the warm-ups and one round outlast the deadline: no second round
    (5.0, 1),  # far past it: still exactly two calls per precision
    (0.001, 5),  # fast: every round, the deadline never reached
])
def test_probe_starts_no_round_after_its_deadline(cost_s, rounds):
    from defonet.precision import probe

    clock, log = FakeClock(), []
    result = probe(fake_network(clock, {"fp32": cost_s, "bf16": cost_s}, log), calls=5,
                   deadline_s=2.0, clock=clock)
    assert result.calls == {"fp32": rounds, "bf16": rounds}
    assert len(log) == 2 * (1 + rounds)
    assert result.settled is (rounds == 5)  # a probe cut short says so
    assert result.choice == "fp32"  # a tie keeps the exact precision


@pytest.mark.parametrize("bf16_over_fp32, choice", [(0.90, "bf16"), (0.97, "fp32"),
                                                    (1.10, "fp32")])
def test_probe_picks_bf16_only_when_clearly_faster(bf16_over_fp32, choice):
    from defonet.precision import BF16_MIN_GAIN, probe

    assert 0.90 < 1 - BF16_MIN_GAIN < 0.97
    clock = FakeClock()
    result = probe(fake_network(clock, {"fp32": 0.0144, "bf16": 0.0144 * bf16_over_fp32}, []),
                   clock=clock)
    assert result.choice == choice


@pytest.fixture
def probes(monkeypatch, tmp_path):
    """A CPU with native bf16, an empty cache folder, and the real probe (on the real tiny
    network) recorded, its verdict set to `probes.choice` so both outcomes can be tested."""
    import dataclasses

    from defonet import hardware
    from defonet import precision as precision_choice

    monkeypatch.setattr(hardware, "native_bf16", lambda: True)
    monkeypatch.setenv("DEFONET_CACHE_DIR", str(tmp_path / "cache"))
    real_probe = precision_choice.probe

    class Recorder(list):
        choice = "bf16"

        def __call__(self, run):
            result = real_probe(run)
            self.append(result)
            return dataclasses.replace(result, choice=self.choice, settled=True)

    recorder = Recorder()
    monkeypatch.setattr(precision_choice, "probe", recorder)
    return recorder


def cache_files(tmp_path):
    return sorted((tmp_path / "cache").glob("precision-*.json"))


def test_auto_measures_once_then_reuses_the_cached_choice(tmp_path, probes):
    path = tiny_checkpoint(tmp_path / "generator.pt")
    first = Predictor.from_checkpoint(path)  # the default is auto
    assert (first.precision, first.precision_source) == ("bf16", "measured")
    assert len(probes) == 1 and set(probes[0].calls) == {"fp32", "bf16"}
    [cached] = cache_files(tmp_path)
    assert json.loads(cached.read_text())["choice"] == "bf16"
    probes.choice = "fp32"  # a new probe would now say fp32: the cache must win
    again = Predictor.from_checkpoint(path)
    assert (again.precision, again.precision_source) == ("bf16", "cached")
    assert len(probes) == 1


def test_auto_measures_again_when_the_key_changes(tmp_path, probes, monkeypatch):
    import torch

    from defonet import hardware

    path = tiny_checkpoint(tmp_path / "generator.pt")
    Predictor.from_checkpoint(path)
    assert len(probes) == 1
    # another architecture (the same grid and conditions, wider channels)
    wider = tiny_checkpoint(tmp_path / "wider.pt", channels=(4, 12))
    assert Predictor.from_checkpoint(wider).precision_source == "measured"
    # another CPU, another torch version, another thread count: each its own measurement
    monkeypatch.setattr(hardware, "cpu_model", lambda: "Another CPU @ 3.0GHz")
    assert Predictor.from_checkpoint(path).precision_source == "measured"
    monkeypatch.setattr(torch, "__version__", "0.0.1")
    assert Predictor.from_checkpoint(path).precision_source == "measured"
    monkeypatch.setattr(torch, "get_num_threads", lambda: 97)
    assert Predictor.from_checkpoint(path).precision_source == "measured"
    assert len(probes) == 5 and len(cache_files(tmp_path)) == 5
    assert Predictor.from_checkpoint(path).precision_source == "cached"


def test_a_probe_cut_short_decides_for_this_process_only(tmp_path, probes, monkeypatch):
    """On a machine too loaded for the probe to finish its rounds, the choice is not kept:
    the next process measures again."""
    import dataclasses

    from defonet import precision as precision_choice

    real_probe = precision_choice.probe
    monkeypatch.setattr(precision_choice, "probe",
                        lambda run: dataclasses.replace(real_probe(run), settled=False))
    path = tiny_checkpoint(tmp_path / "generator.pt")
    for _ in range(2):
        predictor = Predictor.from_checkpoint(path)
        assert predictor.precision_source == precision_choice.BUSY_SOURCE
    assert cache_files(tmp_path) == []


def test_an_explicit_precision_is_honoured_without_a_probe(tmp_path, probes, capsys):
    path = tiny_checkpoint(tmp_path / "generator.pt")
    for precision in ("fp32", "bf16"):
        predictor = Predictor.from_checkpoint(path, precision=precision)
        assert (predictor.precision, predictor.precision_source) == (precision, "given")
    assert probes == [] and cache_files(tmp_path) == []
    assert capsys.readouterr().err == ""  # native bf16 here: no warning


@pytest.mark.parametrize("content", [b"\xff\xfe not json", b"[1, 2]", b'{"choice": "bf16"}',
                                     b""])
def test_a_corrupt_cache_file_is_measured_again_and_rewritten(tmp_path, probes, content):
    path = tiny_checkpoint(tmp_path / "generator.pt")
    Predictor.from_checkpoint(path)
    [cached] = cache_files(tmp_path)
    good = json.loads(cached.read_text())
    cached.write_bytes(content)
    predictor = Predictor.from_checkpoint(path)
    assert (predictor.precision, predictor.precision_source) == ("bf16", "measured")
    assert json.loads(cached.read_text()) == {**good, "best_ms": ANY, "calls": ANY}
    # a file whose choice is not a precision is not believed either
    cached.write_text(json.dumps({**good, "choice": "fp16"}))
    assert Predictor.from_checkpoint(path).precision_source == "measured"


def test_an_unwritable_cache_folder_is_one_warning_not_a_failure(tmp_path, probes, capsys,
                                                                 monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("DEFONET_CACHE_DIR", str(blocker / "cache"))
    path = tiny_checkpoint(tmp_path / "generator.pt")
    predictor = Predictor.from_checkpoint(path)
    assert (predictor.precision, predictor.precision_source) == ("bf16", "measured")
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "warning" in err and "measured again" in err


def test_the_probe_leaves_the_fp32_network_as_loaded(tmp_path, view, probes):
    """The probe runs bf16 on a channels-last copy: a choice of fp32 predicts exactly what an
    explicit fp32 predictor does."""
    png, cam_yaml = view
    path = tiny_checkpoint(tmp_path / "generator.pt")
    probes.choice = "fp32"
    auto = Predictor.from_checkpoint(path)
    assert (auto.precision, auto.precision_source) == ("fp32", "measured")
    kwargs = dict(material="plywood", payload_kg=5.0, load_position_m=0.3, roi=roi())
    explicit = Predictor.from_checkpoint(path, precision="fp32").predict(png, cam_yaml, **kwargs)
    assert np.array_equal(auto.predict(png, cam_yaml, **kwargs).output, explicit.output)
    for parameter in auto.loaded.generator.parameters():
        assert parameter.is_contiguous()


def test_auto_is_fp32_without_native_bf16_and_bf16_then_warns(monkeypatch, tmp_path, capsys):
    from defonet import hardware
    from defonet import precision as precision_choice

    def no_probe(run):
        raise AssertionError("no probe without native bf16")

    monkeypatch.setattr(hardware, "native_bf16", lambda: False)
    monkeypatch.setattr(precision_choice, "probe", no_probe)
    monkeypatch.setenv("DEFONET_CACHE_DIR", str(tmp_path / "cache"))
    path = tiny_checkpoint(tmp_path / "generator.pt")
    auto = Predictor.from_checkpoint(path)
    assert (auto.precision, auto.precision_source) == ("fp32", "no native bf16")
    assert capsys.readouterr().err == ""
    # An explicit bf16 is honoured; without native units it says, in one line, why it is slow.
    assert Predictor.from_checkpoint(path, precision="bf16").precision == "bf16"
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "warning: bf16" in err and "emulated" in err
    assert not (tmp_path / "cache").exists()


def test_native_bf16_reads_the_cpu_capability(monkeypatch):
    import torch

    from defonet import hardware

    for amx, avx512_bf16, expected in ((False, False, False), (True, False, True),
                                       (False, True, True)):
        monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda v=amx: v)
        monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda v=avx512_bf16: v)
        assert hardware.native_bf16() is expected
        assert ("native bf16: yes" in hardware.describe_cpu()) is expected
        assert ("AMX" in hardware.cpu_capability()) is amx
