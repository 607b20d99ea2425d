"""The IcGAN as a LightningModule with manual optimisation (paper §III, docs/architecture.md).

Per training step: `critic_steps` critic updates (Wasserstein loss, and on every `gp_every`-th
update the gradient penalty), then one generator update on β L_AE + (1−β) L_gan. With β = 1 (the
autoencoder baseline) the critic is never run. The learning rate follows the paper: `lr_initial`
for the first `lr_initial_epochs` epochs, then `lr`, times `lr_gamma` per epoch after that (1 =
the paper's constant rate); the last `lr_anneal_epochs` of the budget lower it toward zero.

With `optim.ema_decay` > 0 (not in the paper) an exponential moving average of the generator's
weights is kept beside it and is what validation scores, what is exported and what is calibrated:
the standard remedy for a GAN generator whose weights oscillate from step to step (measured here:
the foam IcGAN's validation error jumped 0.6 → 1.4 → 0.7 voxel between consecutive epochs, so the
epoch picked — and the route verdicts — depended on the seed).

Validation reads the maximum deflection (in voxels) off the predicted surface with
`defonet.geometry.readout` — the TSDF zero crossing when the TSDF head is on (sub-voxel), the
occupancy centroid otherwise — against the same readout of the target, both relative to the
undeformed body: `val/deflection_error_vox` is the monitored metric.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import lightning as L
import torch

from defonet.models.checkpoint import TSDF_OCCUPIED_BELOW_VOXELS
from defonet.models.critic import build_critic
from defonet.models.generator import build_generator
from defonet.models.losses import (
    critic_loss,
    generator_total,
    gradient_penalty,
    tsdf_l1,
    weighted_bce,
)
from defonet.models.settings import LossSpec, OptimSpec, TrainerSpec


def iou(predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-sample IoU of boolean grids (B, ...); 1 where both are empty."""
    p = predicted.flatten(1).bool()
    t = target.flatten(1).bool()
    inter = (p & t).sum(1).float()
    union = (p | t).sum(1).float()
    return torch.where(union > 0, inter / union.clamp(min=1), torch.ones_like(union))


@dataclass(frozen=True)
class CriticPair:
    """A step's critic inputs at the critic's scored resolution (`model.critic.input_pool`),
    pooled once for all its passes: the partial input (B, 1, r, r, r), the real and the
    generated (detached) output channels (B, C, r, r, r), the condition (B, D), and a function
    giving the two outputs at full resolution, for a per-voxel penalty mix under pooling."""

    input: torch.Tensor
    real: torch.Tensor
    fake: torch.Tensor
    condition: torch.Tensor
    full_resolution: Callable[[], tuple[torch.Tensor, torch.Tensor]]


class IcGAN(L.LightningModule):
    def __init__(self, model_cfg: Mapping, loss_cfg: Mapping, optim_cfg: Mapping,
                 condition_dim: int, pitch_m: float = 1.0, trainer_cfg: Mapping | None = None):
        super().__init__()
        # not trainer_cfg: how a step runs is no hyperparameter, and a resume may change it
        # (max_epochs), which MLflow refuses for a logged param
        self.save_hyperparameters(ignore=["trainer_cfg"])
        self.automatic_optimization = False
        self.model_cfg = dict(model_cfg)
        self.loss_cfg = dict(loss_cfg)
        self.loss = LossSpec.from_config(self.loss_cfg)
        self.optim = OptimSpec.from_config(dict(optim_cfg))
        self.pitch_m = float(pitch_m)
        # How the step runs (input layout, the deterministic mode's NaN fill): conf/trainer;
        # None (a module built outside `train`) runs contiguous and leaves torch's flags alone.
        self.run_spec = None if trainer_cfg is None else TrainerSpec.from_config(dict(trainer_cfg))
        self.memory_format = (torch.channels_last_3d if self.run_spec is not None
                              and self.run_spec.memory_format == "channels_last_3d"
                              else torch.contiguous_format)
        self._fill_before: bool | None = None
        self._teacher = None  # models.distill, set by distil_from
        self.generator = build_generator(self.model_cfg, condition_dim)
        self.tsdf_head = self.generator.spec.tsdf_head
        self.truncation = self.generator.spec.truncation_voxels
        self.critic = build_critic(self.model_cfg, condition_dim, in_channels=1 + self.generator.n_heads)
        self.beta = self.loss.beta
        self.generator_ema = None
        if self.optim.ema_decay > 0:
            # A registered submodule, so Lightning checkpoints (and `ckpt_path=last`) carry it.
            self.generator_ema = copy.deepcopy(self.generator).requires_grad_(False)
            self.register_buffer("ema_updates", torch.zeros((), dtype=torch.long))
        self.adversarial = self.loss.adversarial
        # Counts critic updates, for the lazy gradient penalty (`loss.gp_every`); a buffer so a
        # resumed run penalises on the same updates as an uninterrupted one.
        self.register_buffer("critic_updates", torch.zeros((), dtype=torch.long))

    def start_from(self, generator_state: Mapping[str, torch.Tensor]) -> None:
        """Begin from trained generator weights (an autoencoder's exported generator): the
        generator and its average both, so the first validation scores exactly those weights
        and the adversarial fine-tune starts where the autoencoder ended."""
        self.generator.load_state_dict(generator_state, strict=True)
        if self.generator_ema is not None:
            self.generator_ema.load_state_dict(generator_state, strict=True)

    # -- helpers --------------------------------------------------------------------------
    @property
    def output_kind(self) -> str:
        return self.generator.spec.output_kind

    @property
    def readout_kind(self) -> str:
        return "tsdf" if self.tsdf_head else "fraction"

    def forward(self, occupancy: torch.Tensor, condition: torch.Tensor) -> dict[str, torch.Tensor]:
        return self.generator(occupancy, condition)

    def _laid_out(self, grid: torch.Tensor) -> torch.Tensor:
        """A (B, C, R, R, R) convolution input in the configured layout: oneDNN then runs its
        channels-last kernels throughout (each layer's output keeps the input's layout)."""
        if self.memory_format is torch.contiguous_format:
            return grid
        return grid.contiguous(memory_format=self.memory_format)

    def _fake_channels(self, out: Mapping[str, torch.Tensor]) -> list[torch.Tensor]:
        channels = [torch.sigmoid(out["logits"])]
        if self.tsdf_head:
            channels.append(out["tsdf"] / self.truncation)
        return channels

    def _real_channels(self, batch: Mapping[str, torch.Tensor]) -> list[torch.Tensor]:
        channels = [batch["target_fraction"]]
        if self.tsdf_head:
            channels.append(batch["target_tsdf"] / self.truncation)
        return channels

    def _scored(self, channels: list[torch.Tensor]) -> torch.Tensor:
        """(B, R, R, R) grids as one (B, C, r, r, r) critic input at its scored resolution:
        each pooled on its own (`model.critic.input_pool`) and stacked after, so no
        full-resolution stack is written or read (at 64³ those copies, the pooling of the
        stack and its backward were a third of an IcGAN step on CPU)."""
        return torch.cat([self.critic.pool(grid.unsqueeze(1)) for grid in channels], dim=1)

    def _score(self, x_scored: torch.Tensor, output: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        """The critic on the pair: the input and the output both at the scored resolution."""
        return self.critic(self._laid_out(torch.cat([x_scored, output], dim=1)), c)

    def _gan_scale(self, channels: list[torch.Tensor]) -> float:
        """Keep β meaning the same at every resolution: L_AE is a *mean* over N output values
        (per-value gradient ~1/N) while the gradient-penalised critic is 1-Lipschitz over the
        whole grid (per-value gradient ~1/√N). Without 1/√N the adversarial term outweighs
        L_AE ~√N-fold (20× at 64³) and the occupancy collapses to empty early in training."""
        if not self.loss.gan_normalise:
            return 1.0
        return float(sum(grid[0].numel() for grid in channels)) ** -0.5

    def _ae_terms(self, out, batch) -> dict[str, torch.Tensor]:
        # fp32 under bf16 autocast too: a mean over 262,144 voxels of log-probabilities
        bce = weighted_bce(out["logits"].float(), batch["target_fraction"], self.loss.alpha)
        terms = {"bce": bce, "loss_ae": bce}
        if self.tsdf_head:
            l1 = tsdf_l1(out["tsdf"], batch["target_tsdf"],
                         self.loss.tsdf_band_weight, self.truncation,
                         batch.get("undeformed_tsdf"), self.loss.tsdf_change_weight)
            terms["tsdf_l1"] = l1
            terms["loss_ae"] = bce + self.loss.tsdf_weight * l1
        return terms

    def distil_from(self, teacher, weight: float) -> None:
        """Also learn the frozen `teacher` generator's TSDF, `weight` × its band-weighted L1
        (models.distill). The teacher is no submodule: not trained, not saved, not exported."""
        if not self.tsdf_head:
            raise ValueError("distillation learns a TSDF: the student needs its TSDF head")
        self.__dict__["_teacher"] = teacher.eval().requires_grad_(False)
        self._distill_weight = float(weight)

    def _distill_terms(self, out, x, c, loss_ae) -> dict[str, torch.Tensor]:
        with torch.no_grad():
            taught = self._teacher(x, c, ("tsdf",))["tsdf"]
        l1 = tsdf_l1(out["tsdf"], taught, self.loss.tsdf_band_weight, self.truncation)
        return {"distill_l1": l1, "loss_ae": loss_ae + self._distill_weight * l1}

    def on_fit_start(self) -> None:
        if self._teacher is not None:
            self._teacher.to(self.device)
        if self.run_spec is not None and not self.run_spec.fill_uninitialized_memory:
            self._fill_before = torch.utils.deterministic.fill_uninitialized_memory
            torch.utils.deterministic.fill_uninitialized_memory = False

    def on_fit_end(self) -> None:
        if self._fill_before is not None:  # the flag is process-wide: put it back
            torch.utils.deterministic.fill_uninitialized_memory = self._fill_before
            self._fill_before = None

    def predicted_occupancy(self, out: Mapping[str, torch.Tensor]) -> torch.Tensor:
        if self.tsdf_head:
            return out["tsdf"] < TSDF_OCCUPIED_BELOW_VOXELS
        return out["logits"] >= 0.0

    def predicted_volume(self, out: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """The grid the readout reads: TSDF (voxel units) or occupancy probability."""
        return out["tsdf"] if self.tsdf_head else torch.sigmoid(out["logits"])

    def _log_all(self, prefix: str, values: Mapping[str, torch.Tensor], batch_size: int) -> None:
        for name, value in values.items():
            self.log(f"{prefix}/{name}", value.detach().float(), on_step=False, on_epoch=True,
                     batch_size=batch_size, sync_dist=True)

    @property
    def inference_generator(self):
        """The weights that are validated, exported and calibrated: the average when kept."""
        return self.generator if self.generator_ema is None else self.generator_ema

    @torch.no_grad()
    def _update_average(self) -> None:
        if self.generator_ema is None:
            return
        decay = self.optim.ema_decay_at(int(self.ema_updates))
        # One foreach call over all tensors: the same lerp per element as a loop of lerp_.
        torch._foreach_lerp_(list(self.generator_ema.parameters()),
                             list(self.generator.parameters()), 1.0 - decay)
        for averaged, current in zip(self.generator_ema.buffers(), self.generator.buffers()):
            averaged.copy_(current)
        self.ema_updates += 1

    # -- optimisation ---------------------------------------------------------------------
    def configure_optimizers(self):
        betas = (self.optim.beta1, self.optim.beta2)
        lr = self.optim.lr_initial
        # fused=None is torch's choice (foreach), what `optim.fused: false` means
        fused = True if self.optim.fused else None
        opt_g = torch.optim.Adam(self.generator.parameters(), lr=lr, betas=betas, fused=fused)
        opt_d = torch.optim.Adam(self.critic.parameters(), lr=self.critic_lr(lr), betas=betas,
                                 fused=fused)
        return [opt_g, opt_d]

    def current_lr(self) -> float:
        return self.optim.generator_lr(self.current_epoch, self.trainer.max_epochs)

    def critic_lr(self, generator_lr: float) -> float:
        return self.optim.critic_lr_for(generator_lr)

    def on_train_epoch_start(self) -> None:
        lr = self.current_lr()
        opt_g, opt_d = self.optimizers()
        for opt, value in ((opt_g, lr), (opt_d, self.critic_lr(lr))):
            for group in opt.optimizer.param_groups if hasattr(opt, "optimizer") else opt.param_groups:
                group["lr"] = value
        self.log("train/lr", lr, on_step=False, on_epoch=True, sync_dist=True)
        self.log("train/critic_lr", self.critic_lr(lr), on_step=False, on_epoch=True, sync_dist=True)

    def _critic_pair(self, batch, out) -> CriticPair:
        """What every critic pass of a step reads, pooled once (`CriticPair`)."""
        detached = {k: v.detach() for k, v in out.items()}

        def full_resolution():
            return (torch.stack(self._real_channels(batch), dim=1),
                    torch.stack(self._fake_channels(detached), dim=1))

        return CriticPair(self.critic.pool(batch["input"].unsqueeze(1)),
                          self._scored(self._real_channels(batch)),
                          self._scored(self._fake_channels(detached)), batch["condition"],
                          full_resolution)

    def _critic_step(self, opt_d, pair: CriticPair) -> dict[str, torch.Tensor]:
        """One critic update on the pair at its scored resolution."""
        # real and fake as one batch: one pass of each layer instead of two (the critic has
        # no batch statistics, so each sample's score is the same either way)
        d_real, d_fake = self._score(pair.input.repeat(2, 1, 1, 1, 1),
                                     torch.cat([pair.real, pair.fake]),
                                     pair.condition.repeat(2, 1)).chunk(2)
        loss_d = critic_loss(d_real, d_fake)
        logs = {"wasserstein": (d_real - d_fake).mean()}
        # Lazy regularisation: the penalty (its double backward is ~60 % of a critic update on
        # CPU) every `gp_every`-th update, weighted `gp_every` × so its average pull is the same.
        every = self.loss.gp_every
        if int(self.critic_updates) % every == 0:
            gp, logs["gp_grad_norm"] = self._penalty(pair, self.loss.gp_lambda * every)
            loss_d = loss_d + gp
            logs["gp"] = gp / every
        opt_d.zero_grad()
        self.manual_backward(loss_d)
        opt_d.step()
        self.critic_updates += 1
        return {"loss_d": loss_d, **logs}

    def _penalty(self, pair: CriticPair, lam: float):
        """The gradient penalty on the critic's gradient w.r.t. the full-resolution output.
        Average pooling by k is linear, so a per-sample mix of the pooled pair is the pooled
        mix, and it spreads each pooled gradient evenly over k³ voxels: the full-resolution
        norm is the pooled one times k^(-3/2). A per-voxel mix does not commute with the
        pooling; it is made at full resolution and pooled."""
        pool = self.critic.spec.input_pool
        mode = self.loss.gp_interpolation
        if pool == 1 or mode == "sample":
            return gradient_penalty(
                lambda output: self._score(pair.input, output, pair.condition),
                pair.real, pair.fake, lam, mode, norm_scale=float(pool) ** -1.5)
        real, fake = pair.full_resolution()
        return gradient_penalty(
            lambda output: self._score(pair.input, self.critic.pool(output), pair.condition),
            real, fake, lam, mode)

    def training_step(self, batch, batch_idx):
        opt_g, opt_d = self.optimizers()
        x, c = batch["input"], batch["condition"]
        logs: dict[str, torch.Tensor] = {}
        # One generator forward serves the critic steps and the generator step: the critic
        # steps do not change the generator, so a second forward would recompute the same
        # values (it cost ~12 % of an IcGAN step on CPU).
        out = self.generator(self._laid_out(x.unsqueeze(1)), c)
        if self.adversarial:
            pair = self._critic_pair(batch, out)
            self.critic.requires_grad_(True)
            for _ in range(self.loss.critic_steps):
                logs.update(self._critic_step(opt_d, pair))
            # The generator step must not leave gradients in (or spend time on) the critic.
            self.critic.requires_grad_(False)
        terms = self._ae_terms(out, batch)
        if self._teacher is not None:
            terms.update(self._distill_terms(out, x, c, terms["loss_ae"]))
        fake_scores = None
        if self.adversarial:
            channels = self._fake_channels(out)
            fake_scores = (self._score(pair.input, self._scored(channels), c)
                           * self._gan_scale(channels))
        loss_g = generator_total(terms["loss_ae"], fake_scores, self.beta)
        opt_g.zero_grad()
        self.manual_backward(loss_g)
        opt_g.step()
        self._update_average()
        if self.adversarial:
            self.critic.requires_grad_(True)
            logs["loss_gan"] = -fake_scores.mean()
        logs.update(terms)
        logs["loss_g"] = loss_g
        logs["iou"] = iou(self.predicted_occupancy(out), batch["target_binary"]).mean()
        self._log_all("train", logs, x.shape[0])
        return loss_g.detach()

    # -- validation -----------------------------------------------------------------------
    def deflection_errors_vox(self, out, batch) -> dict[str, torch.Tensor]:
        from defonet.geometry.readout import max_deflection_voxels_torch

        kind = self.readout_kind
        if self.tsdf_head:
            undeformed, target = batch["undeformed_tsdf"], batch["target_tsdf"]
        else:
            undeformed, target = batch["undeformed_fraction"], batch["target_fraction"]
        predicted = self.predicted_volume(out).float()
        truth = max_deflection_voxels_torch(undeformed, target, kind).float()
        guess = max_deflection_voxels_torch(undeformed, predicted, kind).float()
        undefined = torch.isnan(guess)
        # A prediction with no readable surface counts as "no deflection" (the do-nothing
        # answer), and the share of such predictions is logged so it cannot hide.
        guess = torch.where(undefined, torch.zeros_like(guess), guess)
        truth = torch.nan_to_num(truth, nan=0.0)
        return {"error": (guess - truth).abs(), "baseline": truth.abs(),
                "undefined": undefined.float(), "predicted": guess, "truth": truth}

    def validation_step(self, batch, batch_idx):
        x, c = batch["input"], batch["condition"]
        out = self.inference_generator(x, c)
        n = x.shape[0]
        terms = self._ae_terms(out, batch)
        terms["iou"] = iou(self.predicted_occupancy(out), batch["target_binary"]).mean()
        d = self.deflection_errors_vox(out, batch)
        terms["deflection_error_vox"] = d["error"].mean()
        terms["deflection_error_m"] = d["error"].mean() * self.pitch_m
        terms["baseline_deflection_error_vox"] = d["baseline"].mean()
        terms["readout_undefined_fraction"] = d["undefined"].mean()
        self._log_all("val", terms, n)
        self.log("val/deflection_error_max_vox", d["error"].max(), on_step=False, on_epoch=True,
                 reduce_fx="max", batch_size=n, sync_dist=True)
        return terms["deflection_error_vox"]
