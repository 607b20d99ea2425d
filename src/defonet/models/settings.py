"""How the IcGAN trains, as typed specs: loss weights (conf/loss), optimiser schedule
(conf/optim), the Lightning trainer (conf/trainer) and the calibrated margin measured after
training (the `calibration` block of conf/train.yaml).

Built once from the composed config and validated once, like `GeneratorSpec`; the YAML is the
only home of their values (`defonet.config.spec_from_mapping` requires every key).
"""

from __future__ import annotations

from dataclasses import dataclass

from defonet.config import FromConfig, require
from defonet.data.dataset import SPLITS, TEST_SPLIT
from defonet.models.calibration import SCORES
from defonet.models.losses import INTERPOLATION

MEMORY_FORMATS = ("channels_last_3d", "contiguous")


@dataclass(frozen=True)
class LossSpec(FromConfig):
    CONFIG_KEY = "loss"

    name: str
    #: weighted BCE: weight of occupied voxels (1 − alpha for empty ones)
    alpha: float
    #: generator total = beta · L_AE + (1 − beta) · L_gan; 1 = the autoencoder alone
    beta: float
    tsdf_weight: float
    tsdf_band_weight: float
    tsdf_change_weight: float
    gp_lambda: float
    gp_interpolation: str
    #: the gradient penalty is computed every `gp_every`-th critic update, `gp_every` × as heavy
    gp_every: int
    critic_steps: int
    gan_normalise: bool

    def __post_init__(self) -> None:
        for name in ("alpha", "beta"):
            value = getattr(self, name)
            require(0.0 <= value <= 1.0, f"loss.{name}={value} must lie in [0, 1]")
        require(self.gp_lambda >= 0, f"loss.gp_lambda={self.gp_lambda} must be >= 0")
        require(self.tsdf_weight >= 0, f"loss.tsdf_weight={self.tsdf_weight} must be >= 0")
        for name in ("tsdf_band_weight", "tsdf_change_weight"):
            value = getattr(self, name)
            require(value > 0, f"loss.{name}={value} must be > 0")
        require(self.critic_steps >= 1, f"loss.critic_steps={self.critic_steps} must be >= 1")
        require(self.gp_every >= 1, f"loss.gp_every={self.gp_every} must be >= 1")
        require(self.gp_interpolation in INTERPOLATION,
                f"loss.gp_interpolation={self.gp_interpolation!r} is not one of "
                f"{list(INTERPOLATION)}")

    @property
    def adversarial(self) -> bool:
        return self.beta < 1.0



@dataclass(frozen=True)
class OptimSpec(FromConfig):
    CONFIG_KEY = "optim"

    lr_initial: float
    lr_initial_epochs: int
    #: per-epoch factor on `lr` after the initial epochs (1 = constant)
    lr_gamma: float
    lr: float
    #: the share of a fixed budget's epochs, at its end, over which the rate falls linearly
    #: toward zero (0 = none, 1 = the whole run)
    lr_anneal_fraction: float
    beta1: float
    beta2: float
    #: None = the critic follows the generator's schedule
    critic_lr: float | None
    #: decay of the generator's exponential moving average (0 = off): validation, the exported
    #: generator and the calibration use the averaged weights
    ema_decay: float
    #: Adam's fused kernel (one pass over all parameters) instead of the per-tensor one
    fused: bool

    def __post_init__(self) -> None:
        for name in ("lr", "lr_initial"):
            require(getattr(self, name) > 0, f"optim.{name}={getattr(self, name)} must be > 0")
        for name in ("beta1", "beta2"):
            value = getattr(self, name)
            require(0.0 <= value < 1.0, f"optim.{name}={value} must lie in [0, 1)")
        require(self.lr_initial_epochs >= 0, "optim.lr_initial_epochs must be >= 0")
        require(0.0 < self.lr_gamma <= 1.0, f"optim.lr_gamma={self.lr_gamma} must lie in (0, 1]")
        require(0.0 <= self.lr_anneal_fraction <= 1.0,
                f"optim.lr_anneal_fraction={self.lr_anneal_fraction} must lie in [0, 1]")
        if self.critic_lr is not None:
            require(self.critic_lr > 0, f"optim.critic_lr={self.critic_lr} must be > 0")
        require(0.0 <= self.ema_decay < 1.0, f"optim.ema_decay={self.ema_decay} must lie in [0, 1)")

    def generator_lr(self, epoch: int, max_epochs: int | None = None) -> float:
        """The generator's rate in `epoch` (0-based): `lr_initial` for `lr_initial_epochs`
        epochs, then `lr · lr_gamma^(epochs since)`. Over the last K = round(lr_anneal_fraction
        · max_epochs) epochs of the budget that rate is scaled by (epochs left) / (K + 1): at a
        constant rate a fine-tune's weights keep moving away from where it started (the
        generalisation fine-tune's validation error rose 0.054 -> 0.090 voxel over 8 epochs;
        0.054 -> 0.079 with the falling rate). No budget (None or -1, a run capped only by
        the clock) means no tail."""
        rate = (self.lr_initial if epoch < self.lr_initial_epochs
                else self.lr * self.lr_gamma ** (epoch - self.lr_initial_epochs))
        if max_epochs is None or max_epochs <= 0:
            return rate
        anneal_epochs = round(self.lr_anneal_fraction * max_epochs)
        epochs_left = max_epochs - epoch
        if anneal_epochs and epochs_left <= anneal_epochs:
            rate *= max(epochs_left, 1) / (anneal_epochs + 1)
        return rate

    def ema_decay_at(self, updates: int) -> float:
        """The average's decay after `updates` generator steps: `ema_decay`, held lower at the
        start ((1 + n) / (10 + n)) so the average is not dominated by the random
        initialisation in a run of only a few hundred steps."""
        return min(self.ema_decay, (1.0 + updates) / (10.0 + updates))

    def critic_lr_for(self, generator_lr: float) -> float:
        """The critic follows the generator unless `critic_lr` fixes it: a WGAN-GP critic
        diverges (Wasserstein estimate in the hundreds) at rates ~1e-3."""
        return generator_lr if self.critic_lr is None else self.critic_lr



@dataclass(frozen=True)
class TrainerSpec(FromConfig):
    CONFIG_KEY = "trainer"

    accelerator: str
    devices: int | str
    num_nodes: int
    strategy: str
    max_epochs: int
    #: wall-clock cap "DD:HH:MM:SS" (a capped run is no longer bit-reproducible); None = none
    max_time: str | None
    deterministic: bool
    #: Lightning's precision, or "auto": bf16-mixed on a CPU with native bf16, else 32
    precision: int | str
    #: torch CPU threads; None = torch's default
    threads: int | None
    #: the layout of the convolutions' input: channels_last_3d or contiguous
    memory_format: str
    #: with `deterministic`, torch fills every new tensor with NaN to expose reads of
    #: uninitialised memory; false skips that debugging aid (results stay bit-identical)
    fill_uninitialized_memory: bool
    log_every_n_steps: int
    check_val_every_n_epoch: int
    limit_train_batches: int | float | None
    limit_val_batches: int | float | None
    #: true, false or "auto" (a terminal only)
    enable_progress_bar: bool | str
    enable_model_summary: bool

    def __post_init__(self) -> None:
        require(self.max_epochs >= 1, f"trainer.max_epochs={self.max_epochs} must be >= 1")
        require(self.num_nodes >= 1, f"trainer.num_nodes={self.num_nodes} must be >= 1")
        require(self.threads is None or self.threads >= 1,
                f"trainer.threads={self.threads} must be >= 1 or null")
        require(self.memory_format in MEMORY_FORMATS,
                f"trainer.memory_format={self.memory_format!r} is not one of "
                f"{list(MEMORY_FORMATS)}")
        require(self.enable_progress_bar in (True, False, "auto"),
                f"trainer.enable_progress_bar={self.enable_progress_bar!r} is not true, false "
                "or auto")


    def resolved_precision(self) -> int | str:
        """`auto`: bf16 autocast (fp32 master weights) on a CPU with native bf16 units, where
        it measured faster; fp32 elsewhere (emulated bf16 is ~20x slower) and on GPUs."""
        if self.precision != "auto":
            return self.precision
        from defonet import hardware

        return "bf16-mixed" if self.accelerator == "cpu" and hardware.native_bf16() else 32

    def lightning_kwargs(self, progress_bar: bool) -> dict:
        """The `lightning.Trainer` arguments (no sanity validation: the first real validation
        comes one epoch later, and a 2-core run cannot spare the extra pass)."""
        kwargs = dict(accelerator=self.accelerator, devices=self.devices,
                      num_nodes=self.num_nodes, strategy=self.strategy,
                      max_epochs=self.max_epochs, deterministic=self.deterministic,
                      precision=self.resolved_precision(), log_every_n_steps=self.log_every_n_steps,
                      check_val_every_n_epoch=self.check_val_every_n_epoch,
                      enable_progress_bar=progress_bar,
                      enable_model_summary=self.enable_model_summary, num_sanity_val_steps=0)
        for key in ("max_time", "limit_train_batches", "limit_val_batches"):
            if getattr(self, key) is not None:
                kwargs[key] = getattr(self, key)
        return kwargs


@dataclass(frozen=True)
class CalibrationSpec(FromConfig):
    """The split-conformal margin stored in generator.pt after training (models.calibration)."""

    CONFIG_KEY = "calibration"

    #: miscoverage: the interval holds the FEM value with probability >= 1 - alpha; null = none
    alpha: float | None
    #: the held-out split it is measured on (the validation split; never train or test)
    split: str
    #: conformity score: absolute |error| or relative |error| / (predicted sag + floor)
    score: str
    #: the relative score's floor, in voxels of the dataset's grid
    scale_floor_voxels: float
    #: a condition field with a margin per value (e.g. material); null = one pooled margin
    group_by: str | None

    def __post_init__(self) -> None:
        if self.alpha is not None:
            require(0.0 < self.alpha < 1.0, f"calibration.alpha={self.alpha} must lie in (0, 1)")
        require(self.score in SCORES,
                f"calibration.score={self.score!r} is not one of {list(SCORES)}")
        require(self.scale_floor_voxels > 0,
                f"calibration.scale_floor_voxels={self.scale_floor_voxels} must be > 0")
        require(self.split in SPLITS and self.split != TEST_SPLIT,
                f"calibration.split={self.split!r} must be a held-out split other than "
                f"{TEST_SPLIT!r} (the evaluation reports coverage there): one of "
                f"{[s for s in SPLITS if s != TEST_SPLIT]}")
