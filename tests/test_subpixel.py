"""The sub-pixel form of a stride-2 transposed convolution is the same linear map."""

import shutil

import pytest
import torch

from defonet.models.generator import Generator
from defonet.models.subpixel import conv_transpose3d_by_phases, tap_matrices
from factories import generator_spec


@pytest.mark.parametrize("batch,c_in,c_out,side", [(1, 16, 2, 8), (3, 5, 3, 4), (2, 8, 16, 1)])
def test_equals_the_transposed_convolution(batch, c_in, c_out, side):
    torch.manual_seed(batch + c_in)
    x = torch.randn(batch, c_in, side, side, side)
    weight = torch.randn(c_in, c_out, 4, 4, 4)
    reference = torch.nn.functional.conv_transpose3d(x, weight, stride=2, padding=1)
    got = conv_transpose3d_by_phases([x[:, :1], x[:, 1:]], tap_matrices(weight))
    assert got.shape == reference.shape
    torch.testing.assert_close(got, reference, rtol=1e-5, atol=1e-5)


def test_each_kernel_entry_lands_on_its_output_voxel():
    """A single input voxel and a single kernel entry: the output is one voxel, where the
    transposed convolution puts it (2·i − 1 + k per axis): an index mix-up moves or loses it."""
    x = torch.zeros(1, 1, 4, 4, 4)
    x[0, 0, 1, 2, 3] = 1.0
    for k in [(0, 1, 2), (3, 0, 1), (2, 3, 3)]:
        weight = torch.zeros(1, 1, 4, 4, 4)
        weight[0, 0, k[0], k[1], k[2]] = 2.0
        out = conv_transpose3d_by_phases([x], tap_matrices(weight))
        expected = tuple(2 * i - 1 + kk for i, kk in zip((1, 2, 3), k, strict=True))
        hits = out[0, 0].nonzero().tolist()
        inside = all(0 <= e < 8 for e in expected)
        assert hits == ([list(expected)] if inside else [])
        if inside:
            assert float(out[0, 0][expected]) == 2.0


def test_refuses_shapes_it_does_not_compute():
    with pytest.raises(ValueError, match="4, 4, 4"):
        tap_matrices(torch.zeros(2, 2, 2, 2, 2))
    with pytest.raises(ValueError, match="do not fit"):
        conv_transpose3d_by_phases([torch.zeros(1, 3, 4, 4, 4)],
                                   tap_matrices(torch.zeros(2, 1, 4, 4, 4)))


@pytest.mark.parametrize("batch,offset_shape", [(2, "bias"), (2, "one"), (3, "each")])
def test_adds_a_bias_or_a_term_while_interleaving(batch, offset_shape):
    torch.manual_seed(7)
    x = torch.randn(batch, 4, 3, 3, 3)
    weight = torch.randn(4, 3, 4, 4, 4)
    offset = {"bias": torch.randn(3), "one": torch.randn(1, 3, 6, 6, 6),
              "each": torch.randn(batch, 3, 6, 6, 6)}[offset_shape]
    plain = torch.nn.functional.conv_transpose3d(x, weight, stride=2, padding=1)
    expected = plain + (offset.view(1, 3, 1, 1, 1) if offset.dim() == 1 else offset)
    got = conv_transpose3d_by_phases([x], tap_matrices(weight), offset=offset)
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)


def test_the_generator_gives_the_same_output_with_either_head():
    """Inference through the sub-pixel head and through oneDNN's transposed convolution."""
    torch.manual_seed(3)
    fast = Generator(generator_spec(resolution=16, channels=(4, 8), latent_dim=8,
                                    decoder_coordinates=True)).eval()
    slow = Generator(fast.spec).eval()
    slow.load_state_dict(fast.state_dict())
    slow.subpixel_head = False
    x = (torch.rand(2, 1, 16, 16, 16) > 0.6).float()
    with torch.inference_mode():
        a, b = fast(x, torch.zeros(2, 0)), slow(x, torch.zeros(2, 0))
    def head_taps(generator):  # the cached tap matrices of the last level, if it took the path
        last = len(generator.decoder) - 1
        return next(v for k, v in generator._coordinate_terms.items() if k[0][0] == last)[1]

    assert head_taps(fast) is not None and head_taps(slow) is None
    for key in ("logits", "tsdf"):
        torch.testing.assert_close(a[key], b[key], rtol=1e-5, atol=1e-5)


@pytest.mark.skipif(shutil.which("c++") is None and shutil.which("g++") is None,
                    reason="torch.compile's CPU backend needs a C++ compiler")
def test_torch_compile_of_the_inference_generator_gives_the_eager_output():
    """The interleave writes through a strided view of its output (`out=`), which inductor
    once failed to lower ("Cannot view a tensor ..."): a compiled generator could not predict."""
    torch.manual_seed(5)
    generator = Generator(generator_spec(resolution=16, channels=(4, 8), latent_dim=8,
                                         decoder_coordinates=True)).eval()
    x = (torch.rand(1, 1, 16, 16, 16) > 0.6).float()
    with torch.inference_mode():
        eager = generator(x, torch.zeros(1, 0))
        compiled = torch.compile(generator, dynamic=False)(x, torch.zeros(1, 0))
    for key in ("logits", "tsdf"):
        torch.testing.assert_close(compiled[key], eager[key], rtol=1e-5, atol=1e-5)
