"""A stride-2 transposed convolution as eight matrix products (its sub-pixel decomposition).

`conv_transpose3d(x, w, stride=2, padding=1)` with a 4³ kernel writes output voxel 2m + p
along each axis (phase p ∈ {0, 1}) from the two inputs m − 1 + p + t (tap t ∈ {0, 1}), through
kernel index k = 3 − p − 2t. So with the input zero-padded by one voxel, every output phase
is a 2³ correlation over the same padded grid, and all eight phases together are, per tap,
one (8·C_out × C_in) matrix times the padded input shifted by that tap. Flattened, that shift
is an offset: the shifted input is a strided view of the padded one, so the eight products
need no im2col copy, and the phases are interleaved into the output once at the end.

Why: the generator's full-resolution level (16 → 2 channels, 32³ → 64³) is a third of its
FLOPs but, in oneDNN on an AVX2 CPU, two thirds of its time (a 2-channel output blocks
poorly; reports/benchmark.md). As matrix products it runs at BLAS speed. The result is the
same linear map, equal to float rounding (tests/test_subpixel.py). Training uses the products
for the forward and oneDNN's gradients for the backward (`conv_transpose3d_trainable`).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

#: kernel index of (phase p, tap t) along one axis: k = 3 − p − 2t
_KERNEL_INDEX = torch.tensor([[3, 1], [2, 0]])


def tap_matrices(weight: torch.Tensor) -> torch.Tensor:
    """A ConvTranspose3d weight (C_in, C_out, 4, 4, 4) as (8 taps, 8 phases · C_out, C_in):
    taps and phases ordered (x, y, z), the rows phase-major."""
    if weight.dim() != 5 or tuple(weight.shape[2:]) != (4, 4, 4):
        raise ValueError(f"expected a (C_in, C_out, 4, 4, 4) weight, got {tuple(weight.shape)}")
    c_in, c_out = weight.shape[:2]
    k = _KERNEL_INDEX.to(weight.device)
    # (C_in, C_out, px, tx, py, ty, pz, tz) by indexing each kernel axis with [phase][tap]
    per_phase_tap = weight[:, :, k][:, :, :, :, k][:, :, :, :, :, :, k]
    return (per_phase_tap.permute(3, 5, 7, 2, 4, 6, 1, 0)  # tx ty tz px py pz C_out C_in
            .reshape(8, 8 * c_out, c_in).contiguous())


def conv_transpose3d_by_phases(parts: Sequence[torch.Tensor], taps: torch.Tensor,
                               offset: torch.Tensor | None = None) -> torch.Tensor:
    """`conv_transpose3d(cat(parts, dim=1), w, stride=2, padding=1) + offset` with
    `taps = tap_matrices(w)`: the parts (B, C_i, R, R, R), R the same along each axis, are
    copied straight into the zero-padded input (no concatenated copy), and `offset` (a bias,
    or any (B or 1, C_out, 2R, 2R, 2R) term) is added while the phases are interleaved
    (no extra pass over the output); the result is (B, C_out, 2R, 2R, 2R)."""
    first = parts[0]
    batch, r = first.shape[0], first.shape[-1]
    c_in = sum(part.shape[1] for part in parts)
    if any(tuple(part.shape[2:]) != (r, r, r) or part.shape[0] != batch for part in parts) \
            or taps.shape[2] != c_in:
        raise ValueError(f"inputs {[tuple(part.shape) for part in parts]} do not fit tap "
                         f"matrices {tuple(taps.shape)}")
    rows, c_out = taps.shape[1], taps.shape[1] // 8
    p = r + 2  # the padded side
    padded = first.new_zeros(batch, c_in, p, p, p)
    start = 0
    for part in parts:
        padded[:, start:start + part.shape[1], 1:-1, 1:-1, 1:-1] = part
        start += part.shape[1]
    padded = padded.view(batch, c_in, p**3)
    # each tap's shift of the flattened padded grid
    shifts = [(tx * p + ty) * p + tz for tx in (0, 1) for ty in (0, 1) for tz in (0, 1)]
    # Phase sums at every padded position whose 2³ window lies inside the padded grid
    # (the last few are never read); the tail stays allocated so the view below is cubic.
    n = p**3 - shifts[-1]
    phases = first.new_empty(batch, rows, p**3)
    for sums, inputs in zip(phases, padded, strict=True):
        # 2-D products accumulated in place: a (rows × n) strided view is a BLAS operand as
        # it is, where batched matmul + add, or mm(out=) into the view, copied (4.6 and 3.7
        # against 2.0 ms for the 64³ level). beta=0: the first product ignores the garbage.
        head = sums[:, :n]
        for tap, shift in zip(taps, shifts, strict=True):
            head.addmm_(tap, inputs[:, shift:shift + n], beta=0 if shift == 0 else 1)
    # out[b, c, 2m + px, 2n + py, 2l + pz] = phase (px, py, pz) at padded (m + px, n + py, l + pz):
    # that address is linear in (px, py, pz, c, m, n, l), so all eight phases are one strided
    # view and the interleave one elementwise op (eight separate ones: +0.3-0.6 ms at 64³).
    plane = p * p
    phase_stride = c_out * p**3  # between consecutive phases of the rows, pz fastest
    source = phases.as_strided(
        (batch, c_out, r, 2, r, 2, r, 2),
        (phases.stride(0), p**3, plane, 4 * phase_stride + plane, p, 2 * phase_stride + p, 1,
         phase_stride + 1))
    if offset is not None:  # viewed like the interleaved output, a bias broadcast everywhere
        offset = (offset.reshape(-1, c_out, r, 2, r, 2, r, 2) if offset.dim() == 5 else
                  offset.view(1, c_out, 1, 1, 1, 1, 1, 1))
    shape = (batch, c_out, 2 * r, 2 * r, 2 * r)
    if torch.compiler.is_compiling():
        # inductor cannot lower an `out=` into this strided view of the output ("Cannot view
        # a tensor ..."): compiled, the interleave makes a fresh tensor, fused with the add.
        interleaved = source if offset is None else source + offset
        return interleaved.contiguous().view(shape)
    out = first.new_empty(shape)
    interleaved = out.view(batch, c_out, r, 2, r, 2, r, 2)
    if offset is None:
        interleaved.copy_(source)
    else:
        torch.add(source, offset, out=interleaved)
    return out


class _PhasesForward(torch.autograd.Function):
    """The 4³ stride-2 transposed convolution for training: forward as the phase matrix
    products above, backward by oneDNN's own transposed-convolution gradients. Its forward is
    the slow half of oneDNN's kernel at a 2-channel output (measured on one Zen 4 core, batch
    2, 19 → 2 channels, 32³ → 64³: 39 ms forward by oneDNN, 16 ms as products; the backward,
    20 ms, is oneDNN's either way)."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None):
        ctx.save_for_backward(x, weight)
        ctx.has_bias = bias is not None
        offset = None if bias is None else bias
        return conv_transpose3d_by_phases([x], tap_matrices(weight), offset=offset)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        x, weight = ctx.saved_tensors
        mask = [ctx.needs_input_grad[0], ctx.needs_input_grad[1],
                ctx.has_bias and ctx.needs_input_grad[2]]
        grad_x, grad_w, grad_b = torch.ops.aten.convolution_backward(
            grad.contiguous(memory_format=_layout_of(x)), x, weight,
            [weight.shape[1]] if ctx.has_bias else None, [2, 2, 2], [1, 1, 1], [1, 1, 1], True,
            [0, 0, 0], 1, mask)
        return grad_x, grad_w, grad_b if ctx.has_bias else None


def _layout_of(x: torch.Tensor) -> torch.memory_format:
    return (torch.channels_last_3d if x.is_contiguous(memory_format=torch.channels_last_3d)
            and not x.is_contiguous() else torch.contiguous_format)


def conv_transpose3d_trainable(x: torch.Tensor, weight: torch.Tensor,
                               bias: torch.Tensor | None) -> torch.Tensor:
    """`conv_transpose3d(x, weight, bias, stride=2, padding=1)` for a 4³ kernel, differentiable
    (see `_PhasesForward`). For fp32: under bf16 autocast oneDNN's bf16 kernel was as fast
    (one Zen 4 core, slim generator forward + backward, batch 2: 95 against 99 ms)."""
    return _PhasesForward.apply(x, weight, bias)
