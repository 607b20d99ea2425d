"""The LightningDataModule over one dataset folder.

It opens the dataset (checksums verified, so a corrupt shard is refused before training),
refuses a grid that does not match the model, fits the condition encoder on the dataset's
condition domain (every split: conditions are inputs, not labels), warns when a local encoding
has levels no training sample reaches, and serves batches of tensors. With `in_memory` each
sample is unpacked once into tensors of its stored precision (bool occupancy, float16 grids)
and only widened to float32 per batch; without it, samples are unpacked on demand from the
dataset's shard cache (bit-packed occupancy), so memory stays at the size of the shards.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader
from torch.utils.data import Dataset as TorchDataset

from defonet.data.conditions import ConditionEncoder, build_encoder, untrained_levels
from defonet.data.dataset import Dataset, open_dataset
from defonet.errors import DataError

#: Grids a batch carries; the TSDFs only when the dataset has them.
GRID_KEYS = ("input", "target_fraction", "target_binary", "undeformed_fraction", "undeformed_binary")
TSDF_KEYS = ("target_tsdf", "undeformed_tsdf")


class SplitView(TorchDataset):
    """One split of a dataset as torch samples (dict of tensors)."""

    def __init__(self, dataset: Dataset, indices: Sequence[int], encoder: ConditionEncoder,
                 with_tsdf: bool, in_memory: bool = False):
        self.dataset = dataset
        self.indices = list(indices)
        self.with_tsdf = with_tsdf
        raw = dataset.condition_matrix(self.indices)
        self.raw_conditions = raw
        self.encoded = encoder.encode(raw) if len(self.indices) else np.zeros((0, encoder.dim))
        self.keys = GRID_KEYS + (TSDF_KEYS if with_tsdf else ())
        # The unpacked grids in their stored precision (the float16 values widen to float32
        # exactly), so a batch is the same bits as one unpacked on demand.
        self.kept = [self._stored(i) for i in range(len(self.indices))] if in_memory else None

    def _stored(self, item: int) -> dict[str, torch.Tensor]:
        arrays = self.dataset.arrays(self.indices[item])
        return {key: torch.from_numpy(np.ascontiguousarray(
            arrays[key] if arrays[key].dtype == bool else arrays[key].astype(np.float16)))
            for key in self.keys}

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, item: int) -> dict[str, torch.Tensor]:
        if self.kept is not None:
            out = {key: grid.float() for key, grid in self.kept[item].items()}
        else:
            arrays = self.dataset.arrays(self.indices[item])
            out = {key: torch.from_numpy(np.asarray(arrays[key], dtype=np.float32))
                   for key in self.keys}
        out["condition"] = torch.from_numpy(self.encoded[item].astype(np.float32))
        out["raw_condition"] = torch.from_numpy(self.raw_conditions[item].astype(np.float32))
        out["index"] = torch.tensor(self.indices[item])
        return out


class DefoDataModule(L.LightningDataModule):
    def __init__(
        self,
        path: str | Path,
        *,
        resolution: int | None = None,
        batch_size: int = 8,
        num_workers: int = 0,
        condition_kind: str = "continuous",
        condition_bins: int | None = None,
        condition_bits: Mapping[str, int] | None = None,
        condition_kinds: Mapping[str, str] | None = None,
        need_tsdf: bool = False,
        train_split: str = "train",
        val_split: str = "val",
        seed: int = 0,
        max_train_samples: int | None = None,
        in_memory: bool = False,
    ):
        super().__init__()
        self.path = Path(path)
        self.resolution = resolution
        self.batch_size = int(batch_size)
        self.num_workers = int(num_workers)
        self.condition_kind = condition_kind
        self.condition_bins = condition_bins
        self.condition_bits = dict(condition_bits or {})
        self.condition_kinds = dict(condition_kinds or {})
        self.need_tsdf = need_tsdf
        self.train_split = train_split
        self.val_split = val_split
        self.seed = int(seed)
        self.max_train_samples = max_train_samples
        self.in_memory = bool(in_memory)
        self.dataset: Dataset | None = None
        self.encoder: ConditionEncoder | None = None

    @classmethod
    def from_config(cls, cfg, need_tsdf: bool) -> DefoDataModule:
        data = cfg.data
        return cls(
            data.path,
            resolution=int(cfg.model.resolution),
            batch_size=int(data.batch_size),
            num_workers=int(data.get("num_workers", 0)),
            condition_kind=str(cfg.condition.kind),
            condition_bins=cfg.condition.get("bins"),
            condition_bits=dict(cfg.condition.get("bits") or {}),
            condition_kinds=dict(cfg.condition.get("kinds") or {}),
            need_tsdf=need_tsdf,
            train_split=str(data.get("train_split", "train")),
            val_split=str(data.get("val_split", "val")),
            seed=int(cfg.seed),
            max_train_samples=data.get("max_train_samples"),
            in_memory=bool(data.in_memory),
        )

    # Everything is cheap and deterministic, so every process runs it (DDP-safe, no downloads).
    def setup(self, stage: str | None = None) -> None:
        if self.dataset is not None:
            return
        dataset = open_dataset(self.path)
        if self.resolution is not None and dataset.grid.resolution != self.resolution:
            raise DataError(
                f"dataset {self.path} has a {dataset.grid.resolution}³ grid but the model is "
                f"{self.resolution}³ (set model.resolution={dataset.grid.resolution})"
            )
        if self.need_tsdf and not dataset.has_tsdf:
            raise DataError(
                f"dataset {self.path} has no TSDF targets; use a model without the TSDF head "
                f"(model.generator.tsdf_head=false)"
            )
        train = dataset.indices(self.train_split)
        val = dataset.indices(self.val_split)
        if not train:
            raise DataError(f"dataset {self.path} has no '{self.train_split}' samples")
        if not val:
            raise DataError(f"dataset {self.path} has no '{self.val_split}' samples to validate on")
        if self.max_train_samples:
            train = train[: int(self.max_train_samples)]
        # The encoder's range is the dataset's condition domain (every split): conditions are
        # inputs a user chooses, not labels, and a random split must not make a test load a
        # few newtons beyond the lightest training load "out of range". Loads outside what the
        # dataset covers are still refused when predicting.
        self.encoder = build_encoder(
            self.condition_kind, dataset.condition_fields, dataset.condition_matrix(),
            bins=self.condition_bins, bits=self.condition_bits, kinds=self.condition_kinds,
        )
        untrained = untrained_levels(self.encoder, dataset.condition_matrix(train))
        if untrained:
            shown = ", ".join(untrained[:3]) + (", ..." if len(untrained) > 3 else "")
            warnings.warn(
                f"condition.kind={self.condition_kind}: no training sample reaches "
                f"{len(untrained)} of its levels ({shown}); predictions there come from "
                f"untrained weights (use fewer condition.bins or condition=continuous)",
                stacklevel=2)
        self.dataset = dataset
        with_tsdf = dataset.has_tsdf
        self.train_set = SplitView(dataset, train, self.encoder, with_tsdf, self.in_memory)
        self.val_set = SplitView(dataset, val, self.encoder, with_tsdf, self.in_memory)

    @property
    def grid(self):
        return self.dataset.grid

    @property
    def condition_fields(self):
        return self.dataset.condition_fields

    def train_dataloader(self) -> DataLoader:
        generator = torch.Generator().manual_seed(self.seed)
        return DataLoader(self.train_set, batch_size=self.batch_size, shuffle=True,
                          generator=generator, num_workers=self.num_workers,
                          persistent_workers=self.num_workers > 0, drop_last=False)

    def val_dataloader(self) -> DataLoader:
        return DataLoader(self.val_set, batch_size=self.batch_size, shuffle=False,
                          num_workers=self.num_workers, persistent_workers=self.num_workers > 0)
