"""The Defo-Net generator: a conditional 3-D autoencoder with skip connections (paper §III-A).

Encoder: `len(channels)` levels of a 4³ conv + leaky ReLU, each halving the resolution, either by
a 2³ max-pool after a stride-1 conv (the paper) or by the conv's own stride 2 (docs/architecture.md:
2.6× faster on CPU and more accurate in a fixed time). Two FC layers squeeze the bottom feature
map into a latent vector and, after the encoded condition is appended, back. The decoder mirrors
the encoder with 4³ stride-2 transposed convs; before each one the encoder's feature map of the
same resolution is concatenated (the skip connections). Heads: occupancy logits (sigmoid gives
the paper's output) and, optionally, a TSDF in voxel units bounded by `truncation_voxels`.

`decoder_condition` (not in the paper): the condition also modulates every decoder level by
FiLM, h -> h * (1 + gamma(c)) + beta(c) per channel. With the condition only at the latent, a
CPU-budget training learnt the mean deflection and ignored the load (the same ~1.1 cm for every
plywood case). A deflection field is close to a sum of load-dependent amplitudes times
position-dependent shapes, which is what a per-channel scale on spatial features expresses.
The FiLM layers start at zero, so an untrained network is the paper's.

`decoder_coordinates` (not in the paper, CoordConv): each decoder level also sees the voxel
centres' normalised (x, y, z) as three channels. A flat plank's encoder features are the same
at every x, so without them the position along the span reaches the decoder only through the
4³ bottom map, and the predicted sag repeated with the period of a 16³ cell instead of bending.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch
from torch import nn

from defonet.config import spec_from_mapping
from defonet.errors import ConfigError
from defonet.models.subpixel import (
    conv_transpose3d_by_phases,
    conv_transpose3d_trainable,
    tap_matrices,
)

DOWNSAMPLING = ("maxpool", "strided")
#: The last decoder level's transposed-conv kernel: 4 (padding 1, the paper's, overlapping) or 2
#: (no overlap: each input voxel emits its own 2³ block, 8× fewer FLOPs at full resolution).
HEAD_KERNELS = (4, 2)
#: The outputs, in the order of the last level's channels (the TSDF only with its head).
HEADS = ("logits", "tsdf")


@dataclass(frozen=True)
class GeneratorSpec:
    """The generator's shape. No field has a default: conf/model/*.yaml is their one home."""

    resolution: int
    channels: tuple[int, ...]
    latent_dim: int
    condition_dim: int
    downsampling: str
    tsdf_head: bool
    truncation_voxels: float
    negative_slope: float
    decoder_condition: bool
    decoder_coordinates: bool
    head_kernel: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "channels", tuple(int(c) for c in self.channels))
        if self.downsampling not in DOWNSAMPLING:
            raise ConfigError(
                f"model.downsampling={self.downsampling!r} is not one of {list(DOWNSAMPLING)}"
            )
        if not self.channels or min(self.channels) < 1:
            raise ConfigError(f"model.channels must be positive integers, got {list(self.channels)}")
        levels = len(self.channels)
        if self.resolution % (2**levels) or self.resolution // (2**levels) < 1:
            raise ConfigError(
                f"model.resolution={self.resolution} must be divisible by 2**{levels} "
                f"(one halving per encoder level)"
            )
        if self.latent_dim < 1:
            raise ConfigError(f"model.latent_dim must be >= 1, got {self.latent_dim}")
        if self.truncation_voxels <= 0:
            raise ConfigError(f"model.truncation_voxels must be > 0, got {self.truncation_voxels}")
        if self.head_kernel not in HEAD_KERNELS:
            raise ConfigError(f"model.head_kernel={self.head_kernel!r} is not one of "
                              f"{list(HEAD_KERNELS)}")

    @property
    def bottom_resolution(self) -> int:
        return self.resolution // (2 ** len(self.channels))

    @property
    def output_kind(self) -> str:
        """The primary output a checkpoint predicts: the TSDF when that head exists."""
        return "tsdf" if self.tsdf_head else "occupancy"

    @classmethod
    def from_config(cls, model_cfg: Mapping, condition_dim: int) -> GeneratorSpec:
        """From a `model` config node (resolution + `generator` block); every key required."""
        return spec_from_mapping(cls, model_cfg["generator"], "model.generator",
                                 resolution=_resolution(model_cfg),
                                 condition_dim=int(condition_dim))


def _resolution(model_cfg: Mapping) -> int:
    value = model_cfg.get("resolution")
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"model.resolution={value!r} is not an integer")
    return value


class EncoderLevel(nn.Module):
    def __init__(self, in_ch: int, out_ch: int, downsampling: str, slope: float):
        super().__init__()
        if downsampling == "maxpool":
            # A stride-1 4³ conv keeps the size only with asymmetric padding (1 before, 2 after).
            self.body = nn.Sequential(
                nn.ConstantPad3d((1, 2, 1, 2, 1, 2), 0.0),
                nn.Conv3d(in_ch, out_ch, 4, stride=1),
                nn.LeakyReLU(slope),
                nn.MaxPool3d(2),
            )
        else:
            self.body = nn.Sequential(
                nn.Conv3d(in_ch, out_ch, 4, stride=2, padding=1), nn.LeakyReLU(slope)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x)


class FiLM(nn.Module):
    """Per-channel scale and shift of a feature map from the condition vector."""

    def __init__(self, condition_dim: int, channels: int):
        super().__init__()
        self.to_scale_shift = nn.Linear(condition_dim, 2 * channels)
        nn.init.zeros_(self.to_scale_shift.weight)
        nn.init.zeros_(self.to_scale_shift.bias)

    def forward(self, h: torch.Tensor, condition: torch.Tensor) -> torch.Tensor:
        scale, shift = self.to_scale_shift(condition.to(h.dtype)).chunk(2, dim=1)
        view = (h.shape[0], h.shape[1]) + (1,) * (h.dim() - 2)
        return h * (1.0 + scale.view(view)) + shift.view(view)


def coordinate_channels(like: torch.Tensor) -> torch.Tensor:
    """(B, 3, R, R, R) voxel-centre coordinates in [-1, 1] along x, y, z, shaped like `like`."""
    r = like.shape[-1]
    axis = (torch.arange(r, device=like.device, dtype=like.dtype) + 0.5) * (2.0 / r) - 1.0
    grids = torch.meshgrid(axis, axis, axis, indexing="ij")
    return torch.stack(grids).unsqueeze(0).expand(like.shape[0], -1, -1, -1, -1)


class Generator(nn.Module):
    #: Inference runs the full-resolution level as matrix products (models.subpixel); False
    #: keeps oneDNN's transposed convolution there (the benchmark times both).
    subpixel_head = True

    def __init__(self, spec: GeneratorSpec):
        super().__init__()
        self.spec = spec
        ch = spec.channels
        self.encoder = nn.ModuleList(
            EncoderLevel(1 if i == 0 else ch[i - 1], ch[i], spec.downsampling, spec.negative_slope)
            for i in range(len(ch))
        )
        bottom = ch[-1] * spec.bottom_resolution**3
        self.to_latent = nn.Sequential(nn.Linear(bottom, spec.latent_dim), nn.LeakyReLU(spec.negative_slope))
        self.from_latent = nn.Sequential(
            nn.Linear(spec.latent_dim + spec.condition_dim, bottom), nn.ReLU()
        )
        self.n_heads = 2 if spec.tsdf_head else 1
        # Decoder level i (deepest first) sees its input concatenated with the encoder's skip of
        # the same resolution and upsamples ×2; the last one emits the head channels.
        out_channels = list(reversed(ch[:-1])) + [self.n_heads]
        in_channels = [ch[-1]] + out_channels[:-1]
        skips = list(reversed(ch))
        extra = 3 if spec.decoder_coordinates else 0
        kernels = [4] * (len(out_channels) - 1) + [spec.head_kernel]  # the head's is configurable
        self.decoder = nn.ModuleList(
            nn.ConvTranspose3d(c_in + c_skip + extra, c_out, kernel, stride=2,
                               padding=(kernel - 2) // 2)
            for c_in, c_skip, c_out, kernel in zip(in_channels, skips, out_channels, kernels)
        )
        self.film = None
        if spec.decoder_condition and spec.condition_dim:
            self.film = nn.ModuleList(FiLM(spec.condition_dim, c) for c in in_channels)

    def encode(self, occupancy: torch.Tensor) -> list[torch.Tensor]:
        """Feature maps of every encoder level, finest first (the last is the bottom)."""
        features = []
        h = occupancy
        for level in self.encoder:
            h = level(h)
            features.append(h)
        return features

    def bottleneck(self, bottom: torch.Tensor, condition: torch.Tensor) -> torch.Tensor:
        latent = self.to_latent(bottom.flatten(1))
        if self.spec.condition_dim:
            latent = torch.cat([latent, condition.to(latent.dtype)], dim=1)
        r = self.spec.bottom_resolution
        return self.from_latent(latent).view(-1, self.spec.channels[-1], r, r, r)

    def decode(self, h: torch.Tensor, skips: Sequence[torch.Tensor],
               condition: torch.Tensor | None = None,
               head_channels: tuple[int, ...] | None = None) -> torch.Tensor:
        """Raw head channels (B, heads, R, R, R) from the bottleneck output and the skips;
        only `head_channels` of them (indices into HEADS) when given."""
        # Inference skips the coordinate channels' convolution: it is the same tensor every call.
        cached = self.spec.decoder_coordinates and not (self.training or torch.is_grad_enabled())
        last = len(self.decoder) - 1
        for i, (layer, skip) in enumerate(zip(self.decoder, reversed(skips))):
            if self.film is not None:
                h = self.film[i](h, condition)
            if cached:
                h = self._decode_level_cached(i, layer, [h, skip],
                                              head_channels if i == last else None)
            else:
                parts = [h, skip]
                if self.spec.decoder_coordinates:
                    parts.append(coordinate_channels(h))
                joined = torch.cat(parts, dim=1)
                if (i == last and self.subpixel_head and layer.kernel_size == (4, 4, 4)
                        and joined.device.type == "cpu" and joined.dtype == torch.float32
                        and not torch.is_autocast_enabled("cpu")):
                    # the full-resolution level as products in fp32 training too
                    # (models.subpixel; fwd + bwd of the slim generator -17 % on one Zen 4 core)
                    h = conv_transpose3d_trainable(joined, layer.weight, layer.bias)
                else:
                    h = layer(joined)
                if i == last and head_channels is not None:
                    h = h[:, list(head_channels)]
            if i < last:  # in place at inference: the level's output is a fresh tensor
                h = torch.relu_(h) if cached else torch.relu(h)
        return h

    def _decode_level_cached(self, i: int, layer: nn.ConvTranspose3d,
                             parts: Sequence[torch.Tensor],
                             out_channels: tuple[int, ...] | None = None) -> torch.Tensor:
        """`layer(cat[*parts, coordinates])` as `conv(cat(parts)) + conv(coordinates)`: the
        convolution is linear in its input channels and the coordinates are constant, so their
        term is computed once per weight version, dtype and device. Besides the work saved,
        the feature convolution then has a multiple-of-8 channel count, which oneDNN blocks
        well (reports/benchmark.md: slim bf16 8.7 -> 7.2 ms). Results agree to float rounding.

        The full-resolution level in fp32 runs as matrix products instead
        (models.subpixel: its 2-channel output is what oneDNN blocks worst, 9.8 -> 3.6 ms on
        an AVX2 EPYC); under bf16 autocast oneDNN's own kernel stays (AMX runs it well).
        `out_channels`: only these of the layer's outputs (a prediction that needs one head)."""
        features = parts[0]
        n = sum(part.shape[1] for part in parts)
        weight, bias = layer.weight, layer.bias
        # autocast runs the convolution in its own dtype: cache the term in that dtype
        dtype = (torch.get_autocast_dtype(features.device.type)
                 if torch.is_autocast_enabled(features.device.type) else features.dtype)
        level = (i, out_channels)
        key = (level, weight._version, weight.data_ptr(), dtype, features.device,
               self.subpixel_head)
        if out_channels is not None:
            weight = weight[:, list(out_channels)]
            bias = None if bias is None else bias[list(out_channels)]
        cache = self.__dict__.setdefault("_coordinate_terms", {})
        entry = cache.get(key)
        if entry is None:
            for stale in [k for k in cache if k[0] == level]:
                del cache[stale]
            coordinates = coordinate_channels(features[:1, :1].float())
            term = nn.functional.conv_transpose3d(
                coordinates, weight[n:], bias, stride=layer.stride, padding=layer.padding)
            by_phases = (self.subpixel_head and i == len(self.decoder) - 1
                         and layer.kernel_size == (4, 4, 4) and dtype == torch.float32)
            taps = tap_matrices(weight[:n].detach()) if by_phases else None
            cache[key] = entry = (term.to(dtype), taps)
        term, taps = entry
        if taps is not None:
            return conv_transpose3d_by_phases(parts, taps, offset=term)
        out = nn.functional.conv_transpose3d(torch.cat(list(parts), dim=1), weight[:n], None,
                                             stride=layer.stride, padding=layer.padding)
        return out + term.to(out.dtype)

    @property
    def heads(self) -> tuple[str, ...]:
        """The outputs, in the order of the last level's channels."""
        return HEADS[:self.n_heads]

    def forward(self, occupancy: torch.Tensor, condition: torch.Tensor,
                heads: Sequence[str] | None = None) -> dict[str, torch.Tensor]:
        """`occupancy` (B, 1, R, R, R) or (B, R, R, R); `condition` (B, condition_dim).

        Returns `logits` (B, R, R, R) of occupancy and, with the TSDF head, `tsdf` in voxel
        units (tanh-bounded to about ±truncation, like the dataset's clipped targets).
        `heads`: only these outputs (a prediction reads one; at inference with the decoder
        coordinates, the cached path, the other's channel of the last level is not computed).
        """
        wanted = self.heads if heads is None else tuple(heads)
        unknown = [h for h in wanted if h not in self.heads]
        if unknown or not wanted:
            raise ValueError(f"heads {list(wanted)} are not a selection of {list(self.heads)}")
        channels = None if wanted == self.heads else tuple(self.heads.index(h) for h in wanted)
        if occupancy.dim() == 4:
            occupancy = occupancy.unsqueeze(1)
        skips = self.encode(occupancy)
        raw = self.decode(self.bottleneck(skips[-1], condition), skips, condition, channels)
        out = {}
        for k, name in enumerate(wanted):
            if name == "logits":
                out[name] = raw[:, k]
            else:  # 10 % headroom so the clipped targets (exactly ±truncation) stay reachable.
                out[name] = bounded(raw[:, k], 1.1 * self.spec.truncation_voxels)
        return out


def bounded(x: torch.Tensor, bound: float) -> torch.Tensor:
    """bound · tanh(x), written as bound · (2σ(2x) − 1): the same function (to float rounding,
    ~1e-7 of the bound), and PyTorch's CPU sigmoid is ~3x faster than its tanh (64³ on an
    AVX2 EPYC: 0.30 against 0.55 ms, a twentieth of a slim prediction). In float32 even
    under bf16 autocast: near the surface (x ≈ 0) the difference cancels, and bf16's spacing
    at the bound (~0.016 voxel) would land in the result (occupancy flips 0.1 → 0.8 %)."""
    if x.dtype in (torch.float16, torch.bfloat16):
        x = x.float()
    return torch.sigmoid(2.0 * x) * (2.0 * bound) - bound


def build_generator(model_cfg: Mapping, condition_dim: int) -> Generator:
    return Generator(GeneratorSpec.from_config(model_cfg, condition_dim))


def count_parameters(module: nn.Module) -> int:
    return int(sum(p.numel() for p in module.parameters()))
