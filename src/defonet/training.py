"""Train the IcGAN from a composed Hydra config: `train(cfg) -> TrainResult`.

The entry script `src/train.py` and the sweeps call this same function. It validates the config
before any work starts, fits the condition encoder on the training split, trains with Lightning
(manual optimisation, see `models.icgan`), logs to MLflow, and keeps in `cfg.paths.model_dir`:

```
generator.pt          best generator (weights_only-safe, see models.checkpoint), atomic
train_metrics.json    best and last epoch metrics, the validation curve, throughput, and the
                      trained model's identity: weights_sha256, cpu, steps (atomic)
train_config.yaml     the resolved config
mlflow_run_id         the MLflow run, continued when resuming
lightning/best.ckpt   Lightning checkpoints; lightning/last.ckpt resumes with `ckpt_path=last`
```
"""

from __future__ import annotations

import json
import math
import sys
import time
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import lightning as L
import torch
from lightning.fabric.plugins import TorchCheckpointIO
from lightning.pytorch.callbacks import Callback, ModelCheckpoint
from lightning.pytorch.trainer.states import TrainerFn
from omegaconf import DictConfig, OmegaConf

from defonet import outputs
from defonet.config import flatten, require
from defonet.data.conditions import KINDS
from defonet.data.datamodule import DefoDataModule
from defonet.errors import ConfigError, UserError, one_line
from defonet.models.checkpoint import (
    atomic_torch_save,
    generator_weights_sha256,
    load_generator,
    save_generator,
)
from defonet.models.critic import CriticSpec
from defonet.models.distill import DistillSpec, load_teacher
from defonet.models.generator import GeneratorSpec
from defonet.models.icgan import IcGAN
from defonet.models.settings import CalibrationSpec, LossSpec, OptimSpec, TrainerSpec
from defonet.tracking.models import RUN_FILES_FOLDER

GENERATOR_FILE = "generator.pt"
METRICS_FILE = "train_metrics.json"
CONFIG_FILE = "train_config.yaml"
LIGHTNING_DIR = "lightning"
#: Lightning's checkpoint names in LIGHTNING_DIR: the monitored best, and the latest epoch
BEST_CKPT_NAME = "best"
LAST_CKPT_NAME = "last"
RUN_ID_FILE = "mlflow_run_id"
#: What a resume must match: the dataset's hash and the config groups that shape the network.
IDENTITY_FILE = "run_identity.json"
IDENTITY_GROUPS = ("model", "loss", "condition", "distill")
MONITOR_MODES = ("min", "max")
#: The `epoch` of the validation that scores the initial weights (`init_from`) before training.
INITIAL_EPOCH = -1


@dataclass
class TrainResult:
    monitor_value: float
    checkpoint_path: Path
    run_id: str
    metrics: dict = field(default_factory=dict)


# -- config validation -----------------------------------------------------------------------
# Values the checks below convert with float()/int(): a word where a number belongs must name
# its key, not raise a bare ValueError.
# (The loss and optimiser values are typed by their specs, defonet.models.settings.)
_FLOAT_KEYS: tuple[str, ...] = ()
_INT_KEYS = ("data.batch_size", "seed")


_ABSENT = object()


def _require_numbers(cfg: DictConfig) -> None:
    for key in _FLOAT_KEYS + _INT_KEYS:
        value = OmegaConf.select(cfg, key, default=_ABSENT)
        if value is _ABSENT:
            continue
        whole = key in _INT_KEYS
        if isinstance(value, bool) or not isinstance(value, int if whole else (int, float)):
            kind = "an integer" if whole else "a number"
            raise ConfigError(f"{key}={value!r} is not {kind}")


def validate_config(cfg: DictConfig) -> None:
    """Every value a user can get wrong, checked before any work starts (one-line errors)."""
    _require_numbers(cfg)
    # Building the specs checks every loss and optimiser value (and that none is missing).
    LossSpec.from_config(OmegaConf.to_container(cfg.loss, resolve=True))
    OptimSpec.from_config(OmegaConf.to_container(cfg.optim, resolve=True))
    require(cfg.condition.kind in KINDS,
            f"condition.kind={cfg.condition.kind!r} is not one of {list(KINDS)}")
    if cfg.condition.get("bins") is not None:
        least = 2 if cfg.condition.kind == "hat" else 1  # hat functions need two nodes
        require(int(cfg.condition.bins) >= least,
                f"condition.bins={cfg.condition.bins} must be >= {least} for "
                f"condition.kind={cfg.condition.kind}")
    require(int(cfg.data.batch_size) >= 1, f"data.batch_size={cfg.data.batch_size} must be >= 1")
    TrainerSpec.from_config(OmegaConf.to_container(cfg.trainer, resolve=True))
    calibration = CalibrationSpec.from_config(OmegaConf.to_container(cfg.calibration,
                                                                     resolve=True))
    require(calibration.split != cfg.data.train_split,
            f"calibration.split={calibration.split!r} is the training split: a margin measured "
            f"on training samples is too narrow (use the validation split)")
    require(int(cfg.image_every_n_epochs) >= 0, "image_every_n_epochs must be >= 0")
    model_dict = OmegaConf.to_container(cfg.model, resolve=True)
    # Building the specs checks channels, resolution divisibility and the critic layer.
    GeneratorSpec.from_config(model_dict, condition_dim=0)
    CriticSpec.from_config(model_dict, condition_dim=0, in_channels=2)
    if not cfg.data.get("path"):
        raise ConfigError("data.path is not set (which dataset to train on?)")
    if cfg.logger.enabled:
        from defonet.tracking.remote import HttpSettings

        HttpSettings.from_logger(cfg.logger)  # checks the logger.http_* values
    if "distill" in cfg:
        _distill_spec(cfg)
    metric, mode = monitor_of(cfg)
    require(metric.startswith("val/"), f"monitor.metric={metric!r} must be a val/ metric")
    require(mode in MONITOR_MODES, f"monitor.mode={mode!r} is not one of {list(MONITOR_MODES)}")
    margin = cfg.monitor.initial_margin
    require(margin is None or (not isinstance(margin, bool) and isinstance(margin, (int, float))
                               and 0 <= margin < 1),
            f"monitor.initial_margin={margin!r} must be a number in [0, 1) or null")


def _distill_spec(cfg: DictConfig) -> DistillSpec:
    """The `+distill=...` node, checked: a teacher given, a TSDF student."""
    require(not OmegaConf.is_missing(cfg.distill, "teacher"),
            "distill.teacher is not set (which generator.pt to learn from?)")
    require(bool(cfg.model.generator.tsdf_head),
            "distillation learns the teacher's TSDF: it needs model.generator.tsdf_head=true")
    return DistillSpec.from_config(OmegaConf.to_container(cfg.distill, resolve=True))


def monitor_of(cfg: DictConfig) -> tuple[str, str]:
    """(metric, mode) that picks the exported generator; the deflection error by default."""
    return str(cfg.monitor.metric), str(cfg.monitor.mode)


def lightning_checkpoints(model_dir: Path) -> tuple[Path, Path]:
    """(best, last): the Lightning checkpoints a training in `model_dir` writes."""
    folder = model_dir / LIGHTNING_DIR
    return folder / f"{BEST_CKPT_NAME}.ckpt", folder / f"{LAST_CKPT_NAME}.ckpt"


def _resume_path(cfg: DictConfig, model_dir: Path) -> Path | None:
    value = cfg.get("ckpt_path")
    if value in (None, "", "null"):
        return None
    path = lightning_checkpoints(model_dir)[1] if value == "last" else Path(str(value))
    if not path.is_file():
        # A hand run's default model_dir is a fresh folder: resuming means naming the old one.
        hint = (" (name the run to resume: paths.model_dir=<its folder>, e.g. "
                "outputs/<experiment>/<date>/<time>)") if value == "last" else ""
        raise UserError(f"ckpt_path={value}: no checkpoint at {path} to resume from{hint}")
    # A Lightning checkpoint is a zip; one cut short (a full disk, a copy interrupted) has no
    # central directory, or a member whose CRC fails.
    try:
        with zipfile.ZipFile(path) as archive:
            broken = archive.testzip()
    except (zipfile.BadZipFile, OSError) as exc:
        raise UserError(f"ckpt_path={value}: {path} is not a readable checkpoint "
                        f"({one_line(exc)})") from None
    if broken is not None:
        raise UserError(f"ckpt_path={value}: {path} is corrupt (member {broken} fails its CRC)")
    return path


def run_identity(cfg: DictConfig, dataset_hash: str) -> dict:
    return {"dataset_hash": dataset_hash,
            **{group: OmegaConf.to_container(cfg[group], resolve=True)
               for group in IDENTITY_GROUPS if group in cfg}}


def check_resume_identity(model_dir: Path, identity: dict) -> None:
    """A resume continues the same training: refuse, in one line, a different dataset or a
    different model, loss or condition config than the run it resumes was started with."""
    path = model_dir / IDENTITY_FILE
    try:
        recorded = json.loads(path.read_text())
    except FileNotFoundError:
        return  # a model folder from before identities were recorded: nothing to compare
    except (OSError, ValueError) as exc:
        raise UserError(f"ckpt_path: {path} is unreadable ({one_line(exc)})") from None
    if recorded.get("dataset_hash") != identity["dataset_hash"]:
        raise UserError(
            f"ckpt_path: the run in {model_dir} was trained on dataset "
            f"{str(recorded.get('dataset_hash'))[:12]}, data.path now holds "
            f"{identity['dataset_hash'][:12]}; resume on the same data, or train afresh "
            f"(overwrite=true)")
    for group in IDENTITY_GROUPS:
        before, now = recorded.get(group) or {}, identity.get(group) or {}
        if before != now:
            changed = sorted(k for k in set(before) | set(now) if before.get(k) != now.get(k))
            raise UserError(f"ckpt_path: the {group} config differs from the run in {model_dir} "
                            f"(changed: {', '.join(f'{group}.{k}' for k in changed)}); a resume "
                            f"must continue the same training, or train afresh (overwrite=true)")


def _check_fresh_start(cfg: DictConfig, model_dir: Path, resume: Path | None) -> None:
    """A fresh training would overwrite the exported model at its first validation: refuse
    unless asked to (`overwrite=true`) or resuming (`ckpt_path=last`)."""
    existing = model_dir / GENERATOR_FILE
    if resume is None and existing.exists() and not bool(cfg.overwrite):
        raise UserError(f"paths.model_dir={model_dir} already holds a trained model "
                        f"({GENERATOR_FILE}); resume it with ckpt_path=last, or pass "
                        f"overwrite=true to train a new one in its place")


# -- atomic files ----------------------------------------------------------------------------
def _atomic_write_text(path: Path, text: str) -> None:
    outputs.write_text_atomic(path, text)


def _floats(metrics: dict) -> dict[str, float]:
    out = {}
    for key, value in metrics.items():
        try:
            number = float(value)
        except (TypeError, ValueError):
            continue
        out[key] = number if math.isfinite(number) else None
    return out


# -- callbacks -------------------------------------------------------------------------------
class GeneratorExport(Callback):
    """On every validation that improves the monitored metric, write `generator.pt`; after
    every epoch rewrite `train_metrics.json` (best, last and the per-epoch history, which the
    evaluation plots as training curves without querying MLflow). Its state travels in
    Lightning checkpoints, so a resumed run only replaces the exported generator when it really
    beats the earlier best, and keeps the history of the epochs before the interruption."""

    def __init__(self, model_dir: Path, model_cfg: dict, datamodule: DefoDataModule,
                 dataset_hash: str, monitor: str, mode: str,
                 initial_margin: float | None = 0.0):
        self.model_dir = Path(model_dir)
        self.monitor = monitor
        self.initial_margin = None if initial_margin is None else float(initial_margin)
        self.sign = 1.0 if mode == "min" else -1.0  # compare sign * value: lower is better
        self.model_cfg = model_cfg
        self.datamodule = datamodule
        self.dataset_hash = dataset_hash
        self.best = math.inf
        self.best_epoch = -1
        self.best_metrics: dict = {}
        self.samples_per_s: float | None = None
        self.train_seconds = 0.0
        self.history: list[dict] = []
        self._epoch_started = 0.0

    def state_dict(self) -> dict:
        return {"best": self.best, "best_epoch": self.best_epoch, "best_metrics": self.best_metrics,
                "train_seconds": self.train_seconds, "history": self.history}

    def load_state_dict(self, state: dict) -> None:
        self.best = float(state["best"])
        self.best_epoch = int(state["best_epoch"])
        self.best_metrics = dict(state["best_metrics"])
        self.train_seconds = float(state.get("train_seconds", 0.0))
        self.history = list(state.get("history", []))  # absent in checkpoints from before it

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        self._epoch_started = time.perf_counter()

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        seconds = time.perf_counter() - self._epoch_started
        self.train_seconds += seconds
        batches = trainer.num_training_batches
        samples = min(len(self.datamodule.train_set), batches * self.datamodule.batch_size)
        self.samples_per_s = samples * trainer.world_size / max(seconds, 1e-9)
        if trainer.logger is not None:
            trainer.logger.log_metrics({"train/samples_per_s": self.samples_per_s},
                                       step=trainer.current_epoch)
        # Here (after this epoch's validation) train/* and val/* are both the current epoch's.
        metrics = _floats(trainer.callback_metrics)
        self.history = [h for h in self.history if h["epoch"] != trainer.current_epoch]
        self.history.append({"epoch": trainer.current_epoch, **metrics})
        if trainer.is_global_zero:
            self._write_metrics(trainer.current_epoch, metrics)

    def on_validation_end(self, trainer, pl_module) -> None:
        if trainer.sanity_checking or self.monitor not in trainer.callback_metrics:
            return
        metrics = _floats(trainer.callback_metrics)
        # train/* here still hold the previous epoch's aggregates: keep val/* only.
        val_only = {k: v for k, v in metrics.items() if k.startswith("val/")}
        initial = trainer.state.fn == TrainerFn.VALIDATING  # the initial weights, before fit
        epoch = INITIAL_EPOCH if initial else trainer.current_epoch
        if initial:
            self.history = [h for h in self.history if h["epoch"] != epoch]
            self.history.insert(0, {"epoch": epoch, **val_only})
        value = metrics[self.monitor]
        if value is not None and math.isfinite(value) and self._improves(value, initial):
            self.best, self.best_epoch, self.best_metrics = value, epoch, val_only
            if trainer.is_global_zero:
                self._save_generator(pl_module)

    def _improves(self, value: float, initial: bool) -> bool:
        """Better than the best so far; over the initial weights (a trained model) only by
        more than `initial_margin` of their value. A null margin never exports the initial
        weights: they are scored, and the export is the best trained epoch."""
        if initial and self.initial_margin is None:
            return False
        if not math.isfinite(self.best):
            return True
        gain = self.sign * (self.best - value)
        if self.best_epoch == INITIAL_EPOCH and not initial:
            return gain > self.initial_margin * abs(self.best)
        return gain > 0

    def _save_generator(self, pl_module: IcGAN) -> None:
        dm = self.datamodule
        save_generator(
            self.model_dir / GENERATOR_FILE, pl_module.inference_generator,
            model_cfg=self.model_cfg, encoder=dm.encoder, grid=dm.grid,
            output_kind=pl_module.output_kind, condition_fields=dm.condition_fields,
            extra={"dataset_hash": self.dataset_hash, "epoch": self.best_epoch,
                   self.monitor: self.best, "loss": dict(pl_module.loss_cfg),
                   "train_split": dm.train_split, "val_split": dm.val_split},
        )

    def _write_metrics(self, epoch: int, metrics: dict) -> None:
        report = {
            "monitor": self.monitor,
            "monitor_mode": "min" if self.sign > 0 else "max",
            "best_value": self.best if math.isfinite(self.best) else None,
            "best_epoch": self.best_epoch,
            "epochs_run": epoch + 1,
            "train_seconds": round(self.train_seconds, 3),
            "samples_per_s": self.samples_per_s,
            "best": self.best_metrics,
            "last": metrics,
            "history": self.history,
        }
        _atomic_write_text(self.model_dir / METRICS_FILE,
                           json.dumps(report, indent=1, sort_keys=True) + "\n")


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning checkpoints written like every other output (`outputs.atomic_path`): to a
    temporary sibling, renamed into place when whole. Lightning's own writer stages the bytes in
    a temp file elsewhere and then moves it, so a kill during the move, or a full disk, could
    leave a cut `last.ckpt` where the good one was."""

    def save_checkpoint(self, checkpoint, path, storage_options=None) -> None:
        if storage_options is not None:
            raise TypeError("AtomicCheckpointIO takes no storage_options")
        atomic_torch_save(checkpoint, path)


class EpochProgress(Callback):
    """One line per epoch on stderr (the CPU trainer has no progress bar: a 25-minute run must
    still show where it is): epoch, time, the training loss and the monitored value."""

    def __init__(self, name: str, export: GeneratorExport, stream=None):
        self.name = name
        self.export = export
        self.stream = stream
        self._started = 0.0

    def on_train_start(self, trainer, pl_module) -> None:
        self._started = time.perf_counter()

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        if not trainer.is_global_zero:
            return
        metrics = _floats(trainer.callback_metrics)
        export = self.export
        parts = [f"{self.name}: epoch {trainer.current_epoch + 1}/{trainer.max_epochs}",
                 f"{time.perf_counter() - self._started:.0f} s"]
        for key in ("train/loss_ae", "train/loss_d"):
            if metrics.get(key) is not None:
                parts.append(f"{key} {metrics[key]:.4g}")
        value = metrics.get(export.monitor)
        if value is not None:
            parts.append(f"{export.monitor} {value:.4g} (best {export.best:.4g} "
                         f"at epoch {export.best_epoch + 1})")
        print(" · ".join(parts), file=self.stream or sys.stderr, flush=True)


class PredictionImages(Callback):
    """Every N epochs, an image of input / prediction / target for the first val sample."""

    def __init__(self, every_n_epochs: int, datamodule: DefoDataModule):
        self.every = int(every_n_epochs)
        self.datamodule = datamodule

    def on_validation_epoch_end(self, trainer, pl_module) -> None:
        if not self.every or trainer.sanity_checking or not trainer.is_global_zero \
                or trainer.state.fn != TrainerFn.FITTING:
            return
        epoch = trainer.current_epoch
        last = epoch + 1 >= (trainer.max_epochs or 0)
        if epoch % self.every and not last:
            return
        logger = trainer.logger
        if logger is None or not hasattr(logger, "run_id"):
            return
        from defonet.tracking import prediction_figure

        sample = self.datamodule.val_set[0]
        with torch.no_grad():
            out = pl_module.inference_generator(sample["input"][None].to(pl_module.device),
                                      sample["condition"][None].to(pl_module.device))
        predicted = pl_module.predicted_volume(out)[0].cpu().numpy()
        if pl_module.tsdf_head:
            target, label = sample["target_tsdf"].numpy(), "predicted TSDF (vox)"
        else:
            target, label = sample["target_fraction"].numpy(), "predicted occupancy"
        fig = prediction_figure(sample["input"].numpy(), predicted, target,
                                title=f"epoch {epoch}", predicted_label=label)
        logger.experiment.log_figure(logger.run_id, fig, f"predictions/epoch_{epoch:04d}.png")


# -- the entry point ------------------------------------------------------------------------
def _progress_bar(setting: bool | str) -> bool:
    """`auto`: Lightning's bar only on a terminal; a log file keeps the one line per epoch."""
    if setting == "auto":
        return sys.stderr.isatty()
    if not isinstance(setting, bool):
        raise ConfigError(f"trainer.enable_progress_bar={setting!r} is not true, false or auto")
    return setting


def _trainer_kwargs(cfg: DictConfig) -> dict:
    spec = TrainerSpec.from_config(OmegaConf.to_container(cfg.trainer, resolve=True))
    return spec.lightning_kwargs(_progress_bar(spec.enable_progress_bar))


def _make_logger(cfg: DictConfig, model_dir: Path, dataset_hash: str, resuming: bool,
                 parent_run_id: str | None):
    if not cfg.logger.enabled:
        return None
    from defonet.tracking import close_dead_runs, make_logger, run_exists, run_tags
    from defonet.tracking.remote import HttpSettings

    uri = str(cfg.logger.tracking_uri)
    # Before the first request: how long a tracking server may stay silent, retries included.
    HttpSettings.from_logger(cfg.logger).apply()
    run_id_file = model_dir / RUN_ID_FILE
    run_id = None
    if resuming and run_id_file.is_file():
        candidate = run_id_file.read_text().strip()
        run_id = candidate if run_exists(uri, candidate) else None
    for closed in close_dead_runs(uri, str(cfg.logger.experiment_name), keep=run_id):
        print(f"{cfg.experiment_name}: closed MLflow run {closed} as KILLED: the process that "
              "ran it is gone", file=sys.stderr)
    tags = run_tags(dataset_hash, str(cfg.scenario), parent_run_id,
                    extra={"experiment_name": str(cfg.experiment_name), "model": str(cfg.model.name)})
    return make_logger(uri, str(cfg.logger.experiment_name), cfg.logger.artifact_location, tags,
                       run_name=str(cfg.logger.run_name), run_id=run_id)


def train(cfg: DictConfig, extra_callbacks: Sequence[Callback] = (),
          mlflow_parent_run_id: str | None = None) -> TrainResult:
    validate_config(cfg)
    model_dir = Path(str(cfg.paths.model_dir))
    resume = _resume_path(cfg, model_dir)
    _check_fresh_start(cfg, model_dir, resume)
    if cfg.trainer.threads:
        torch.set_num_threads(int(cfg.trainer.threads))
    L.seed_everything(int(cfg.seed), workers=True, verbose=False)

    model_cfg = OmegaConf.to_container(cfg.model, resolve=True)
    datamodule = DefoDataModule.from_config(cfg, need_tsdf=bool(cfg.model.generator.tsdf_head))
    datamodule.setup("fit")
    dataset_hash = datamodule.dataset.hash
    identity = run_identity(cfg, dataset_hash)
    if resume is not None:
        check_resume_identity(model_dir, identity)
    module = IcGAN(model_cfg, OmegaConf.to_container(cfg.loss, resolve=True),
                   OmegaConf.to_container(cfg.optim, resolve=True),
                   condition_dim=datamodule.encoder.dim, pitch_m=datamodule.grid.pitch_m,
                   trainer_cfg=OmegaConf.to_container(cfg.trainer, resolve=True))
    if "distill" in cfg:
        spec = _distill_spec(cfg)
        module.distil_from(load_teacher(spec, datamodule.grid, datamodule.encoder), spec.weight)
    initialised = resume is None and _initialise_from(cfg, module, model_cfg, datamodule)

    logger = _make_logger(cfg, model_dir, dataset_hash, resume is not None, mlflow_parent_run_id)
    monitor, mode = monitor_of(cfg)
    export = GeneratorExport(model_dir, model_cfg, datamodule, dataset_hash, monitor, mode,
                             cfg.monitor.initial_margin)
    best = ModelCheckpoint(dirpath=model_dir / LIGHTNING_DIR, filename=BEST_CKPT_NAME,
                           monitor=monitor, mode=mode, auto_insert_metric_name=False,
                           enable_version_counter=False)
    # A monitor-free checkpoint of its own for `ckpt_path=last`: Lightning 2.6's save_last only
    # writes when the monitored checkpoint improved, so a resume would restart from the best
    # epoch, not the latest.
    latest = ModelCheckpoint(dirpath=model_dir / LIGHTNING_DIR, filename=LAST_CKPT_NAME,
                             monitor=None, save_top_k=1, every_n_epochs=1,
                             auto_insert_metric_name=False, enable_version_counter=False)
    callbacks = [best, latest, export, EpochProgress(str(cfg.experiment_name), export),
                 PredictionImages(cfg.image_every_n_epochs, datamodule),
                 *extra_callbacks]
    trainer = L.Trainer(logger=logger if logger is not None else False, callbacks=callbacks,
                        default_root_dir=str(model_dir), plugins=[AtomicCheckpointIO()],
                        **_trainer_kwargs(cfg))

    run_id = ""
    if logger is not None and trainer.is_global_zero:
        from defonet.tracking import log_dataset_input, loggable_params
        from defonet.tracking.views import NOTE_TAG, run_note, write_monitored_view

        run_id = logger.run_id
        _log_params(logger, loggable_params(flatten(cfg)))
        dvc_version = log_dataset_input(logger.experiment, run_id, datamodule.dataset)
        # The description names the data by the DVC version the Dataset column shows.
        logger.experiment.set_tag(run_id, NOTE_TAG, run_note(
            str(cfg.experiment_name), str(cfg.model.name), dvc_version, monitor, mode))
        write_monitored_view(logger.experiment, logger.experiment_id, monitor)
        _atomic_write_text(model_dir / RUN_ID_FILE, run_id + "\n")
    if trainer.is_global_zero:
        from defonet.tracking import redact_credentials

        if resume is None:
            _atomic_write_text(model_dir / IDENTITY_FILE,
                               json.dumps(identity, indent=1, sort_keys=True) + "\n")

        _atomic_write_text(model_dir / CONFIG_FILE,
                           redact_credentials(OmegaConf.to_yaml(cfg, resolve=True)))

    if initialised:
        # Score the initial weights first: the exported generator is then the best of the
        # initialisation and every fine-tuned epoch, so a fine-tune cannot end worse on
        # validation than the model it started from.
        trainer.validate(module, datamodule=datamodule, verbose=False)
    trainer.fit(module, datamodule=datamodule, ckpt_path=str(resume) if resume else None)

    metrics = _floats(trainer.callback_metrics)
    metrics.update({"best/" + k: v for k, v in export.best_metrics.items()})
    metrics["samples_per_s"] = export.samples_per_s
    if trainer.is_global_zero and (model_dir / GENERATOR_FILE).is_file():
        margin = _calibrate(cfg, model_dir / GENERATOR_FILE, datamodule)
        if margin is not None:
            metrics["calibration/quantile"] = margin
            if logger is not None and math.isfinite(margin):
                logger.log_metrics({"calibration/quantile": margin})
    if trainer.is_global_zero and (model_dir / GENERATOR_FILE).is_file():
        identity = _record_identity(model_dir, _training_batches(trainer))
        metrics["weights_sha256"] = identity["weights_sha256"]
        if logger is not None:
            logger.experiment.set_tag(run_id, "weights_sha256", identity["weights_sha256"])
    if logger is not None and trainer.is_global_zero:
        _log_artifacts(logger, model_dir)
        if cfg.logger.register_model and (model_dir / GENERATOR_FILE).is_file():
            from defonet.tracking.models import log_and_register

            registered = log_and_register(str(cfg.logger.tracking_uri), run_id,
                                          model_dir / GENERATOR_FILE, str(cfg.experiment_name),
                                          monitor, mode, float(export.best),
                                          move_best=bool(cfg.logger.move_best_alias))
            note = " (now @best)" if registered.best else (
                " (better than @best, which stays: logger.move_best_alias=true moves it)"
                if registered.beat_best else "")
            print(f"{cfg.experiment_name}: registered {registered.name} version "
                  f"{registered.version}{note}", file=sys.stderr, flush=True)
    return TrainResult(monitor_value=float(export.best), checkpoint_path=model_dir / GENERATOR_FILE,
                       run_id=run_id, metrics=metrics)


def _initialise_from(cfg: DictConfig, module: IcGAN, model_cfg: dict,
                     datamodule: DefoDataModule) -> bool:
    """`init_from`: start from a trained generator.pt (the scenario's autoencoder, for the
    adversarial fine-tune). It must be this network on this grid with this condition encoding;
    anything else is refused in one line. False when `init_from` is null (from scratch)."""
    value = cfg.get("init_from")
    if value in (None, "", "null"):
        return False
    path = Path(str(value))
    if not path.is_file():
        raise UserError(f"init_from={value}: no generator.pt there to start from")
    try:
        loaded = load_generator(path, expect_grid=datamodule.grid)
    except UserError as exc:
        raise UserError(f"init_from={value}: {exc}") from None
    for key in ("name", "resolution", "generator"):
        if loaded.model_cfg.get(key) != model_cfg.get(key):
            raise UserError(f"init_from={value}: its model.{key} differs from this training's "
                            f"({loaded.model_cfg.get(key)!r} against {model_cfg.get(key)!r})")
    if loaded.encoder.to_dict() != datamodule.encoder.to_dict():
        raise UserError(f"init_from={value}: its condition encoding differs from this "
                        f"training's ({loaded.encoder.kind} on its own fitted ranges against "
                        f"{datamodule.encoder.kind} on {cfg.data.path})")
    module.start_from(loaded.generator.state_dict())
    print(f"{cfg.experiment_name}: starting from {path} (epoch 0 scores it as it is)",
          file=sys.stderr, flush=True)
    return True


def _training_batches(trainer: L.Trainer) -> int:
    """Training batches run (each one generator update), resumed epochs included."""
    return int(trainer.fit_loop.epoch_loop.batch_progress.total.completed)


def _record_identity(model_dir: Path, steps: int) -> dict:
    """Add the trained model's identity to train_metrics.json: the digest of the exported
    weights (independent of pickling and paths), the CPU that trained them and the optimiser
    steps taken. Same inputs, same CPU model: same digest."""
    from defonet.hardware import describe_cpu

    path = model_dir / METRICS_FILE
    report = json.loads(path.read_text()) if path.is_file() else {}
    identity = {"weights_sha256": generator_weights_sha256(model_dir / GENERATOR_FILE),
                "cpu": describe_cpu(), "torch": torch.__version__, "steps": steps}
    report.update(identity)
    _atomic_write_text(path, json.dumps(report, indent=1, sort_keys=True) + "\n")
    return identity


def _calibrate(cfg: DictConfig, path: Path, datamodule: DefoDataModule) -> float | None:
    """Measure the exported generator's split-conformal margin and store it in `path`
    (rewritten atomically); the pooled quantile, or None when calibration is off."""
    from defonet.data.dataset import TEST_SPLIT
    from defonet.models.calibration import calibrate_on_split, describe
    from defonet.models.checkpoint import load_generator, save_calibrated

    spec = CalibrationSpec.from_config(OmegaConf.to_container(cfg.calibration, resolve=True))
    if spec.alpha is None:
        return None
    calibration = calibrate_on_split(
        load_generator(path), datamodule.dataset, spec.split, spec.alpha, spec.score,
        spec.scale_floor_voxels, spec.group_by,
        forbidden_splits=(datamodule.train_split, TEST_SPLIT))
    save_calibrated(path, path, calibration)
    print(f"{cfg.experiment_name}: {describe(calibration)}, stored in {path}", file=sys.stderr,
          flush=True)
    return calibration.quantile


def _log_params(logger, params: dict[str, str]) -> None:
    """Log the config as params; in a resumed run (MLflow params are immutable) values that
    changed, such as `trainer.max_epochs` or `ckpt_path`, go to `resume.<key>` tags instead."""
    logged = logger.experiment.get_run(logger.run_id).data.params
    fresh = {k: v for k, v in params.items() if k not in logged}
    if fresh:
        logger.log_hyperparams(fresh)
    for key, value in params.items():
        if key in logged and logged[key] != value:
            logger.experiment.set_tag(logger.run_id, f"resume.{key}", value)


def _log_artifacts(logger, model_dir: Path) -> None:
    client, run_id = logger.experiment, logger.run_id
    for name, folder in ((GENERATOR_FILE, RUN_FILES_FOLDER), (METRICS_FILE, RUN_FILES_FOLDER),
                         (CONFIG_FILE, "config")):
        path = model_dir / name
        if path.is_file():
            client.log_artifact(run_id, str(path), artifact_path=folder)
