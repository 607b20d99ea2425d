"""Time a training step on this CPU: the current step configuration against the one the
pipeline trained with before (batch 2, fp32, contiguous, NaN-filled fresh memory, per-tensor
Adam, samples unpacked per epoch, critic at 64³), for the IcGAN and the autoencoder.

    .venv/bin/python benchmarks/bench_train.py                  # ~2-3 min on 2 cores
    .venv/bin/python benchmarks/bench_train.py --rounds 6 --extra "data.batch_size=8"

Every variant runs the real training code: `defonet.training`'s datamodule over a synthetic 64³
dataset on disk, `IcGAN.training_step` under a Lightning Trainer (deterministic, as the
pipeline), with the slim model of the CPU profile. The variants take turns, a few steps each
per round, so each sees the same share of a busy machine; a step is the wall time from one
batch's end to the next (data loading included), and the table gives the best round's median.
FLOPs are counted with torch's FlopCounterMode over `gp_every` steps (so the lazy gradient
penalty's share is averaged in). Then the current step of each loss runs a few more steps with
its phases timed (generator forward, critic passes, gradient penalty, backward, optimiser,
EMA, logging, data loading; each phase's own time, nested phases taken out), so the table says
where a step's time goes. Writes reports/bench_train.{md,json}. A benchmark, never a test.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import lightning as L
import numpy as np
import torch
from lightning.pytorch.callbacks import Callback
from omegaconf import OmegaConf
from torch.utils.flop_counter import FlopCounterMode

from defonet import hardware
from defonet.config import compose
from defonet.data.dataset import ConditionField, Sample, write_dataset
from defonet.errors import UserError, one_line
from defonet.geometry.grid import GridSpec
from defonet.models.icgan import IcGAN
from defonet.models.settings import TrainerSpec
from defonet.training import DefoDataModule

ROOT = Path(__file__).resolve().parents[1]
R = 64
FIELDS = [ConditionField("material", "categorical", categories=("plywood", "aluminium")),
          ConditionField("force_n", unit="N"), ConditionField("load_position_m", unit="m")]
#: The step as the pipeline ran it at 1a42e77 (before these options existed); the old step
#: also runs the 64³ level by oneDNN in training (`Generator.subpixel_head` off).
OLD = ("trainer.precision=32", "trainer.memory_format=contiguous",
       "trainer.fill_uninitialized_memory=true", "optim.fused=false", "data.in_memory=false",
       "model.critic.input_pool=1")
LOSSES = ("icgan", "autoencoder")


def synthetic_dataset(folder: Path, n_train: int) -> Path:
    """A plank whose top sags by a condition-dependent amount: 64³, TSDFs, like the bridge."""
    rng = np.random.default_rng(0)
    z = np.arange(R) + 0.5
    samples = []
    for i in range(n_train + 2):
        sag = rng.uniform(0, 4)
        top = 32 - sag * np.sin(np.pi * (np.arange(R) + 0.5) / R)[:, None, None]
        distance = np.broadcast_to(z[None, None, :] - top, (R, R, R))
        tsdf = np.clip(distance, -3, 3).astype(np.float32)
        fraction = np.clip(0.5 - distance, 0, 1).astype(np.float32)
        binary = fraction > 0.5
        view = np.zeros_like(binary)
        view[:, :, 31] = True
        samples.append(Sample(
            name=f"s{i:03d}", split="train" if i < n_train else "val", input_occupancy=view,
            target_fraction=fraction, target_binary=binary, undeformed_fraction=fraction,
            undeformed_binary=binary,
            condition={"material": ("plywood", "aluminium")[i % 2], "force_n": 20 + 10.0 * i,
                       "load_position_m": 0.1 + 0.01 * i},
            target_tsdf=tsdf, undeformed_tsdf=tsdf))
    return write_dataset(folder / "data", samples, GridSpec(R, (0.0, 0.0, 0.0), 0.01), FIELDS)


class StepTimes(Callback):
    """Wall seconds from the previous batch's end (or the epoch's start) to this batch's end."""

    def __init__(self):
        self.times: list[float] = []
        self.cpu_times: list[float] = []
        self._last = self._last_cpu = 0.0

    def on_train_epoch_start(self, trainer, pl_module):
        self._last, self._last_cpu = time.perf_counter(), time.process_time()

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        now, cpu = time.perf_counter(), time.process_time()
        self.times.append(now - self._last)
        self.cpu_times.append(cpu - self._last_cpu)
        self._last, self._last_cpu = now, cpu


class PhaseClock:
    """Wall seconds spent in each labelled phase, exclusive of the labelled phases it calls
    (a critic forward inside the gradient penalty counts as critic forward, once)."""

    def __init__(self):
        self.seconds: dict[str, float] = defaultdict(float)
        self._stack: list[list] = []  # [label, seconds of nested phases]

    def current(self) -> str | None:
        return self._stack[-1][0] if self._stack else None

    def wrap(self, label, fn):
        """`fn` timed under `label` (a string, or a function of the enclosing label)."""
        def timed(*args, **kwargs):
            name = label(self.current()) if callable(label) else label
            self._stack.append([name, 0.0])
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                elapsed = time.perf_counter() - start
                _, nested = self._stack.pop()
                self.seconds[name] += elapsed - nested
                if self._stack:
                    self._stack[-1][1] += elapsed
        return timed


class _Patched:
    """Attributes replaced for the duration of a `with` block, then restored."""

    def __init__(self, replacements: list[tuple[object, str, object]]):
        self.replacements = replacements
        self.saved: list[tuple[object, str, object, bool]] = []

    def __enter__(self):
        for owner, name, value in self.replacements:
            own = name in vars(owner)
            self.saved.append((owner, name, vars(owner).get(name), own))
            setattr(owner, name, value)
        return self

    def __exit__(self, *exc):
        for owner, name, value, own in reversed(self.saved):
            if own:
                setattr(owner, name, value)
            else:
                delattr(owner, name)


class PhaseTimes(Callback):
    """Starts the clock after the first batch (the loader's start is not a step's) and keeps
    the wall time of the steps after it."""

    def __init__(self, clock: PhaseClock):
        self.clock, self.steps, self.wall_s = clock, 0, 0.0
        self._start = 0.0

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        now = time.perf_counter()
        if batch_idx == 0:
            self.clock.seconds.clear()
            self._start = now
        else:
            self.steps += 1
            self.wall_s = now - self._start


#: The phases a step is split into: (label, what it covers).
PHASES = (("data loading", "the loader's next batch (unpack, collate)"),
          ("generator forward", "the generator's forward pass"),
          ("losses", "the autoencoder terms (BCE, TSDF L1)"),
          ("critic pair", "pooling what the critic scores (the pair once a step, the fake again)"),
          ("critic forward", "every critic pass (its update, the penalty, the generator's score)"),
          ("gradient penalty", "the penalty's gradient of the critic (create_graph)"),
          ("critic backward", "the critic loss's backward, the penalty's double backward in it"),
          ("generator backward", "the generator loss's backward (through the critic's score)"),
          ("optimiser", "Adam steps of both networks"),
          ("EMA", "the generator average's update"),
          ("logging", "the step's logged values"),
          ("rest", "Lightning's loop, zero_grad, the step's glue"))


def phase_times(variant: Variant, steps: int) -> dict:
    """Milliseconds per step in each phase of `variant`'s training step (PHASES)."""
    from torch.utils.data import dataloader

    clock = PhaseClock()
    module = variant.module
    backward = clock.wrap(lambda outer: "critic backward" if outer == "critic update"
                          else "generator backward", module.manual_backward)
    loader = dataloader._SingleProcessDataLoaderIter
    patches = [(module.generator, "forward", clock.wrap("generator forward",
                                                         module.generator.forward)),
               (module.critic, "forward", clock.wrap("critic forward", module.critic.forward)),
               (module, "_critic_pair", clock.wrap("critic pair", module._critic_pair)),
               (module, "_scored", clock.wrap("critic pair", module._scored)),
               (module, "_critic_step", clock.wrap("critic update", module._critic_step)),
               (module, "_penalty", clock.wrap("gradient penalty", module._penalty)),
               (module, "_ae_terms", clock.wrap("losses", module._ae_terms)),
               (module, "manual_backward", backward),
               (module, "_update_average", clock.wrap("EMA", module._update_average)),
               (module, "_log_all", clock.wrap("logging", module._log_all)),
               (torch.optim.Adam, "step", clock.wrap("optimiser", torch.optim.Adam.step)),
               (loader, "_next_data", clock.wrap("data loading", loader._next_data))]
    timer = PhaseTimes(clock)
    with _Patched(patches):
        variant.fit(steps + 1, timer)
    per_step = {name: 1e3 * seconds / timer.steps for name, seconds in clock.seconds.items()}
    # the critic update's own time (its loss, zero_grad) is not a phase: it stays in the rest
    per_step.pop("critic update", None)
    per_step["rest"] = 1e3 * timer.wall_s / timer.steps - sum(per_step.values())
    return {"variant": variant.name, "steps": timer.steps,
            "step_ms": 1e3 * timer.wall_s / timer.steps,
            "phases_ms": {name: round(per_step.get(name, 0.0), 3) for name, _ in PHASES}}


class Variant:
    def __init__(self, name: str, loss: str, overrides: list[str], data: Path, work: Path,
                 old: bool = False):
        self.name, self.loss = name, loss
        self.cfg = compose("train", ["+experiment=bridge", f"loss={loss}", f"data.path={data}",
                                     "logger=none", "trainer.max_time=null",
                                     f"paths.model_dir={work / 'model'}",
                                     *overrides])
        cfg = self.cfg
        torch.manual_seed(0)
        self.datamodule = DefoDataModule.from_config(cfg, need_tsdf=True)
        self.datamodule.setup("fit")
        self.module = IcGAN(OmegaConf.to_container(cfg.model, resolve=True),
                            OmegaConf.to_container(cfg.loss, resolve=True),
                            OmegaConf.to_container(cfg.optim, resolve=True),
                            condition_dim=self.datamodule.encoder.dim,
                            trainer_cfg=OmegaConf.to_container(cfg.trainer, resolve=True))
        if old:
            self.module.generator.subpixel_head = False
        self.spec = TrainerSpec.from_config(OmegaConf.to_container(cfg.trainer, resolve=True))
        self.batch = int(cfg.data.batch_size)
        self.rounds: list[list[float]] = []
        self.cpu_rounds: list[list[float]] = []
        self.flops_per_step = 0.0

    def fit(self, steps: int, timer: Callback | None = None) -> None:
        trainer = L.Trainer(accelerator="cpu", devices=1, max_epochs=1, logger=False,
                            deterministic=self.spec.deterministic,
                            precision=self.spec.resolved_precision(),
                            limit_train_batches=steps, limit_val_batches=0,
                            num_sanity_val_steps=0, enable_checkpointing=False,
                            enable_progress_bar=False, enable_model_summary=False,
                            callbacks=[timer] if timer else [])
        trainer.fit(self.module, datamodule=self.datamodule)

    def timed_round(self, steps: int) -> None:
        timer = StepTimes()
        self.fit(steps + 1, timer)  # the first step of a fit pays the loader's start
        self.rounds.append(timer.times[1:])
        self.cpu_rounds.append(timer.cpu_times[1:])

    def count_flops(self) -> None:
        steps = int(self.cfg.loss.gp_every) if self.loss == "icgan" else 1
        # The nominal FLOPs of the network's layers: with oneDNN's kernel at the 64³ level
        # (the sub-pixel products do the same arithmetic in calls the counter does not see).
        generator = self.module.generator
        own = generator.subpixel_head
        generator.subpixel_head = False
        try:
            with FlopCounterMode(display=False) as counter:
                self.fit(steps)
        finally:
            generator.subpixel_head = own
        self.flops_per_step = counter.get_total_flops() / steps

    def result(self) -> dict:
        best = min(statistics.median(r) for r in self.rounds)
        cpu = min(statistics.median(r) for r in self.cpu_rounds)
        return {"cpu_s_per_sample": cpu / self.batch,"variant": self.name, "loss": self.loss, "batch_size": self.batch,
                "precision": str(self.spec.resolved_precision()),
                "step_s": best, "samples_per_s": self.batch / best,
                "gflop_per_sample": self.flops_per_step / self.batch / 1e9,
                "gflop_per_s": self.flops_per_step / best / 1e9,
                "rounds": [round(statistics.median(r), 4) for r in self.rounds]}


def report(results: dict) -> str:
    lines = [f"# Training step: old vs new ({results['when']})", "",
             f"Machine: {results['machine']}; torch {results['torch']}, {results['threads']} "
             f"threads, load {results['load']} at the start. Slim model, 64³, "
             f"{results['rounds']} interleaved rounds of {results['steps']} steps; a step's time "
             "is the best round's median (data loading included); CPU ms/sample counts the "
             "process's CPU seconds, less sensitive to other processes on the cores.", "",
             "| variant | loss | batch | precision | step s | samples/s | GFLOP/sample | "
             "GFLOP/s | vs old | CPU ms/sample | vs old (CPU) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    old = {r["loss"]: r for r in results["rows"] if r["variant"].startswith("old")}
    for r in results["rows"]:
        lines.append(f"| {r['variant']} | {r['loss']} | {r['batch_size']} | {r['precision']} | "
                     f"{r['step_s']:.3f} | {r['samples_per_s']:.1f} | "
                     f"{r['gflop_per_sample']:.2f} | {r['gflop_per_s']:.1f} | "
                     f"{r['samples_per_s'] / old[r['loss']]['samples_per_s']:.2f}x | "
                     f"{1e3 * r['cpu_s_per_sample']:.0f} | "
                     f"{old[r['loss']]['cpu_s_per_sample'] / r['cpu_s_per_sample']:.2f}x |")
    lines += ["", "Old: " + ", ".join(OLD) + ", the 64³ level by oneDNN in training.", ""]
    lines += phase_table(results.get("phases", []))
    lines += [f"Whole benchmark: {results['seconds']:.0f} s.", ""]
    return "\n".join(lines)


def phase_table(phases: list[dict]) -> list[str]:
    """Where the current step's time goes, ms per step and share, one column pair per loss."""
    if not phases:
        return []
    lines = ["## Where a step's time goes", "",
             f"The current step, {phases[0]['steps']} steps each after the first, every phase "
             "timed on the wall clock without the phases it calls (a critic pass inside the "
             "penalty counts once, as a critic pass). A one-run figure on a busy machine: "
             "read the shares, not the milliseconds.", "",
             "| phase | what | " + " | ".join(f"{p['variant']} ms | share" for p in phases) + " |",
             "|---|---|" + "---|---|" * len(phases)]
    for name, what in PHASES:
        cells = []
        for p in phases:
            ms = p["phases_ms"].get(name, 0.0)
            cells.append(f"{ms:.1f} | {100 * ms / p['step_ms']:.0f} %" if ms else "– | –")
        lines.append(f"| {name} | {what} | " + " | ".join(cells) + " |")
    lines.append("| step | | " + " | ".join(f"{p['step_ms']:.1f} | 100 %" for p in phases)
                 + " |")
    return lines + [""]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=4, help="timed steps per round")
    parser.add_argument("--phase-steps", type=int, default=8,
                        help="steps of each loss's current step timed phase by phase (0: none)")
    parser.add_argument("--loss", choices=LOSSES, nargs="*", default=list(LOSSES))
    parser.add_argument("--extra", action="append", default=[], metavar="OVERRIDES",
                        help="another new-step variant, with these space-separated overrides")
    parser.add_argument("--out", type=Path, default=ROOT / "reports" / "bench_train.md")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    started = time.perf_counter()
    load = f"{os.getloadavg()[0]:.1f}"
    with tempfile.TemporaryDirectory(prefix="bench-train-") as folder:
        work = Path(folder)
        data = synthetic_dataset(work, n_train=8 * (args.steps + 1))
        variants = []
        for loss in args.loss:
            variants.append(Variant(f"old {loss}", loss, list(OLD), data, work, old=True))
            variants.append(Variant(f"new {loss}", loss, [], data, work))
            for extra in args.extra:
                variants.append(Variant(f"new {loss} {extra}", loss, extra.split(), data, work))
        for variant in variants:
            variant.fit(2)  # warm-up: oneDNN primitives, allocator
            variant.count_flops()
        for _ in range(args.rounds):
            for variant in variants:
                variant.timed_round(args.steps)
        phases = [phase_times(v, args.phase_steps) for v in variants
                  if args.phase_steps and v.name in {f"new {loss}" for loss in args.loss}]
    results = {"machine": hardware.describe_cpu(), "torch": torch.__version__,
               "threads": torch.get_num_threads(), "load": load, "rounds": args.rounds,
               "steps": args.steps, "when": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
               "rows": [v.result() for v in variants], "phases": phases,
               "seconds": time.perf_counter() - started}
    text = report(results)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    args.out.with_suffix(".json").write_text(json.dumps(results, indent=1) + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except UserError as exc:  # a bad --extra override: one line, not a traceback
        print(f"bench_train: {one_line(exc)}", file=sys.stderr)
        sys.exit(2)
