"""Baselines: the Euler-Bernoulli prediction is the beam formula; no-deformation is the body."""

from __future__ import annotations

import math

import numpy as np
import pytest

from defonet.evaluation import baselines


def bridge_meta(**changes):
    meta = {"scene": "bridge", "length_m": 0.6, "force_n": 111.0, "load_position_m": 0.3,
            "youngs_modulus_pa": 9e9, "second_moment_m4": 0.3 * 0.006**3 / 12}
    meta.update(changes)
    return meta


def test_midspan_load_gives_the_textbook_pl3_over_48ei():
    meta = bridge_meta()
    beam = baselines.euler_bernoulli_prediction(meta)
    expected = meta["force_n"] * meta["length_m"] ** 3 / (
        48 * meta["youngs_modulus_pa"] * meta["second_moment_m4"])
    assert beam.max_deflection_m == pytest.approx(expected, rel=1e-6)
    assert beam.max_x_m == pytest.approx(0.3, abs=1e-3)


@pytest.mark.parametrize("load_position_m", [0.1, 0.2, 0.45])
def test_off_centre_load_matches_the_closed_form_maximum(load_position_m):
    meta = bridge_meta(load_position_m=load_position_m)
    length, force = meta["length_m"], meta["force_n"]
    stiffness = meta["youngs_modulus_pa"] * meta["second_moment_m4"]
    b = min(load_position_m, length - load_position_m)  # distance to the nearer support
    # Max of a simply supported beam under a point load (Roark): F b (L² − b²)^1.5 / (9√3 L EI),
    # at sqrt((L² − b²)/3) from the support farther from the load.
    expected = force * b * (length**2 - b**2) ** 1.5 / (9 * math.sqrt(3) * length * stiffness)
    where = math.sqrt((length**2 - b**2) / 3)
    if load_position_m < length / 2:  # the far support is the right one
        where = length - where
    beam = baselines.euler_bernoulli_prediction(meta)
    assert beam.max_deflection_m == pytest.approx(expected, rel=1e-5)
    assert beam.max_x_m == pytest.approx(where, abs=1e-3)


def test_beam_profile_scales_with_force_over_stiffness_and_is_zero_off_the_span():
    x = np.linspace(-0.1, 0.7, 81)
    base = baselines.euler_bernoulli_profile_m(bridge_meta(), x)
    doubled = baselines.euler_bernoulli_profile_m(bridge_meta(force_n=222.0), x)
    stiffer = baselines.euler_bernoulli_profile_m(bridge_meta(youngs_modulus_pa=18e9), x)
    np.testing.assert_allclose(doubled, 2 * base)
    np.testing.assert_allclose(stiffer, base / 2)
    assert np.all(base[(x < 0) | (x > 0.6)] == 0)
    assert np.all(base[(x > 0.01) & (x < 0.59)] > 0)


def test_a_contact_patch_spreads_the_load_and_lowers_the_peak():
    point = baselines.euler_bernoulli_prediction(bridge_meta())
    tiny = baselines.euler_bernoulli_prediction(bridge_meta(load_patch_m=[1e-4, 0.02]))
    wide = baselines.euler_bernoulli_prediction(bridge_meta(load_patch_m=[0.2, 0.02]))
    assert tiny.max_deflection_m == pytest.approx(point.max_deflection_m, rel=1e-6)
    assert wide.max_deflection_m < point.max_deflection_m
    # Total load F spread uniformly over c, centred at mid-span (textbook):
    # δ_max = F (8 L³ − 4 L c² + c³) / (384 E I).
    meta = bridge_meta()
    length, c = meta["length_m"], 0.2
    expected = meta["force_n"] * (8 * length**3 - 4 * length * c**2 + c**3) / (
        384 * meta["youngs_modulus_pa"] * meta["second_moment_m4"])
    assert wide.max_deflection_m == pytest.approx(expected, rel=1e-3)


def test_foam_and_incomplete_meta_get_no_beam_prediction():
    assert math.isnan(baselines.euler_bernoulli_prediction({"scene": "foam"}).max_deflection_m)
    partial = bridge_meta()
    del partial["second_moment_m4"]
    assert math.isnan(baselines.euler_bernoulli_prediction(partial).max_deflection_m)


def test_no_deformation_uses_the_undeformed_body_in_the_readout_kind():
    arrays = {"undeformed_tsdf": np.full((4, 4, 4), 2.0), "undeformed_fraction": np.ones((4, 4, 4)),
              "undeformed_binary": np.ones((4, 4, 4), bool)}
    values, binary = baselines.no_deformation_grids(arrays, "tsdf")
    assert values is arrays["undeformed_tsdf"] and binary.all()
    values, _ = baselines.no_deformation_grids(arrays, "fraction")
    assert values is arrays["undeformed_fraction"]


def test_autoencoder_checkpoint_sits_beside_the_experiment():
    path = baselines.autoencoder_checkpoint_path("bridge", "/repo")
    assert path.as_posix() == "/repo/models/bridge_ae/generator.pt"
