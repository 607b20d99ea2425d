"""The condition-aware Wasserstein critic (paper §III-B).

It scores a (partial input, output) pair stacked as channels. 4³ stride-2 convs with leaky ReLU,
no batch norm (the gradient penalty is per sample, batch statistics would couple samples), and an
unbounded linear score (the authors' sigmoid is wrong for a Wasserstein critic). The condition is
replicated into constant block masks at the resolution of the layer it enters and concatenated
at `condition_layer`: 0 = beside the input, k = after the k-th conv (the paper's choice is 1, the
"second layer"), `len(channels)` = after the last conv.

A convolution is linear in its input channels, so the layer that takes the condition is computed
as `conv(features) + conv(masks)`, and the masks' part, constant over space, as a per-channel sum
of the kernel over the taps that fall inside the grid (`constant_channel_response`). That is the
same function as convolving the concatenated masks (tested to 1e-5, gradients included) at a
fraction of the cost: with a 36-value condition entering 8 feature channels, the masks were 80 %
of that layer's input and most of the critic's — and of the gradient penalty's — time.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from defonet.config import spec_from_mapping
from defonet.errors import ConfigError


@dataclass(frozen=True)
class CriticSpec:
    """The critic's shape. No field has a default: conf/model/*.yaml is their one home."""

    resolution: int
    in_channels: int
    channels: tuple[int, ...]
    condition_dim: int
    condition_layer: int
    negative_slope: float
    #: the (input, output) pair is average-pooled by this factor before the first conv (1 =
    #: the full grid, the paper's); 2 scores a 32³ pair at ~1/8 of the critic's FLOPs
    input_pool: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "channels", tuple(int(c) for c in self.channels))
        n = len(self.channels)
        if not self.channels or min(self.channels) < 1:
            raise ConfigError(f"model.critic.channels must be positive integers, got {list(self.channels)}")
        if isinstance(self.input_pool, bool) or not isinstance(self.input_pool, int) \
                or self.input_pool < 1 or self.resolution % self.input_pool:
            raise ConfigError(f"model.critic.input_pool={self.input_pool!r} must be a whole "
                              f"number >= 1 that divides the resolution {self.resolution}")
        scored = self.scored_resolution
        if scored % (2**n) or scored // (2**n) < 1:
            raise ConfigError(
                f"model.critic has {n} stride-2 layers; the scored resolution {scored} "
                f"(resolution {self.resolution} / input_pool {self.input_pool}) must be "
                f"divisible by 2**{n}"
            )
        if not 0 <= self.condition_layer <= n:
            raise ConfigError(
                f"model.critic.condition_layer={self.condition_layer} does not exist: the critic "
                f"has layers 0..{n} (0 = with the input, {n} = after the last conv)"
            )

    @property
    def scored_resolution(self) -> int:
        """The grid side the convolutions see, after the input pooling."""
        return self.resolution // self.input_pool

    @classmethod
    def from_config(cls, model_cfg: Mapping, condition_dim: int, in_channels: int) -> CriticSpec:
        """From a `model` config node (resolution + `critic` block); every key required."""
        from defonet.models.generator import _resolution

        return spec_from_mapping(cls, model_cfg["critic"], "model.critic",
                                 resolution=_resolution(model_cfg), in_channels=int(in_channels),
                                 condition_dim=int(condition_dim))


def condition_masks(condition: torch.Tensor, resolution: int) -> torch.Tensor:
    """(B, D) → (B, D, r, r, r): each condition value replicated over a constant block."""
    b, d = condition.shape
    return condition.view(b, d, 1, 1, 1).expand(b, d, resolution, resolution, resolution)


def tap_inside(size_in: int, size_out: int, kernel: int, stride: int, padding: int,
               like: torch.Tensor) -> torch.Tensor:
    """(size_out, kernel) 0/1: whether tap k of output i reads a voxel inside the grid (one
    axis); the rest read the zero padding."""
    i = torch.arange(size_out, device=like.device).view(-1, 1)
    k = torch.arange(kernel, device=like.device).view(1, -1)
    position = i * stride - padding + k
    return ((position >= 0) & (position < size_in)).to(like.dtype)


def constant_channel_response(weight: torch.Tensor, size_in: int, size_out: int, stride: int,
                              padding: int) -> torch.Tensor:
    """Response of a 3-D convolution with kernels `weight` (O, D, k, k, k) to D input channels
    that are each 1 everywhere: (O, D, S, S, S), S = size_out. It is the kernel summed over the
    taps inside the grid, contracted one axis at a time (the inside-taps are separable)."""
    inside = tap_inside(size_in, size_out, weight.shape[-1], stride, padding, weight)
    response = torch.einsum("odxyz,kz->odxyk", weight, inside)
    response = torch.einsum("odxyk,jy->odxjk", response, inside)
    return torch.einsum("odxjk,ix->odijk", response, inside)


def conv_with_constant_channels(conv: nn.Conv3d, features: torch.Tensor,
                                values: torch.Tensor) -> torch.Tensor:
    """`conv(cat[features, masks])` where masks are `values` (B, D) each replicated over the
    grid, computed without materialising the masks (see the module docstring)."""
    n = features.shape[1]
    weight = conv.weight
    out = F.conv3d(features, weight[:, :n], conv.bias, conv.stride, conv.padding)
    response = constant_channel_response(weight[:, n:], features.shape[-1], out.shape[-1],
                                         conv.stride[0], conv.padding[0])
    return out + torch.einsum("bd,odxyz->boxyz", values.to(out.dtype), response)


class Critic(nn.Module):
    def __init__(self, spec: CriticSpec):
        super().__init__()
        self.spec = spec
        ch = spec.channels
        convs = []
        for i, c_out in enumerate(ch):
            c_in = spec.in_channels if i == 0 else ch[i - 1]
            if i == spec.condition_layer:
                c_in += spec.condition_dim
            convs.append(nn.Conv3d(c_in, c_out, 4, stride=2, padding=1))
        self.convs = nn.ModuleList(convs)
        self.act = nn.LeakyReLU(spec.negative_slope)
        bottom = spec.scored_resolution // (2 ** len(ch))
        tail_ch = ch[-1] + (spec.condition_dim if spec.condition_layer == len(ch) else 0)
        self.score = nn.Linear(tail_ch * bottom**3, 1)

    def pool(self, pair: torch.Tensor) -> torch.Tensor:
        """The pair as the convolutions see it: averaged over `input_pool`³ blocks."""
        if self.spec.input_pool == 1 or pair.shape[-1] == self.spec.scored_resolution:
            return pair
        return F.avg_pool3d(pair, self.spec.input_pool)

    def _with_condition(self, h: torch.Tensor, condition: torch.Tensor) -> torch.Tensor:
        if not self.spec.condition_dim:
            return h
        masks = condition_masks(condition.to(h.dtype), h.shape[-1])
        return torch.cat([h, masks], dim=1)

    def forward(self, pair: torch.Tensor, condition: torch.Tensor) -> torch.Tensor:
        """`pair` (B, in_channels, R, R, R), `condition` (B, D) → scores (B,). A pair at the
        scored resolution (already pooled by `pool`) is taken as it is."""
        h = self.pool(pair)
        for i, conv in enumerate(self.convs):
            if i == self.spec.condition_layer and self.spec.condition_dim:
                h = self.act(conv_with_constant_channels(conv, h, condition))
            else:
                h = self.act(conv(h))
        if self.spec.condition_layer == len(self.convs):
            h = self._with_condition(h, condition)
        return self.score(h.flatten(1)).squeeze(1)


def build_critic(model_cfg: Mapping, condition_dim: int, in_channels: int) -> Critic:
    return Critic(CriticSpec.from_config(model_cfg, condition_dim, in_channels))
