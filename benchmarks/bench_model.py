"""Benchmark the IcGAN models on this machine: parameter counts, training throughput (samples/s,
the real Lightning training step: critic + gradient penalty + generator), and inference latency.

    .venv/bin/python benchmarks/bench_model.py                 # compact (train + infer), paper (infer)
    .venv/bin/python benchmarks/bench_model.py --paper-train   # also one paper training run (slow)
    .venv/bin/python benchmarks/bench_model.py --json out.json

A benchmark, not a test: numbers depend on the machine and on what else runs on it.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import lightning as L
import torch
from lightning.pytorch.callbacks import Callback
from omegaconf import OmegaConf
from torch.utils.data import DataLoader, Dataset

from defonet.config import compose
from defonet.models.generator import count_parameters
from defonet.models.icgan import IcGAN

CONDITION_DIM = 4  # material one-hot (2) + force + position, the continuous encoding


class RandomBatches(Dataset):
    def __init__(self, n: int, resolution: int):
        self.n, self.r = n, resolution

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        g = torch.Generator().manual_seed(i)
        shape = (self.r,) * 3
        target = (torch.rand(shape, generator=g) > 0.9).float()
        return {"input": (torch.rand(shape, generator=g) > 0.95).float(),
                "target_fraction": target, "target_binary": target,
                "undeformed_fraction": target, "undeformed_binary": target,
                "target_tsdf": 3 - 6 * target, "undeformed_tsdf": 3 - 6 * target,
                "condition": torch.rand(CONDITION_DIM, generator=g)}


class StepTimer(Callback):
    def __init__(self, warmup: int):
        self.warmup, self.times, self.cpu_times, self._t, self._c = warmup, [], [], 0.0, 0.0

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self._t, self._c = time.perf_counter(), time.process_time()

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if batch_idx >= self.warmup:
            self.times.append(time.perf_counter() - self._t)
            self.cpu_times.append(time.process_time() - self._c)


def build(model: str, loss: str) -> tuple[IcGAN, dict]:
    cfg = compose("train", [f"model={model}", f"loss={loss}"])
    module = IcGAN(OmegaConf.to_container(cfg.model), OmegaConf.to_container(cfg.loss),
                   OmegaConf.to_container(cfg.optim), condition_dim=CONDITION_DIM)
    return module, OmegaConf.to_container(cfg)


def training_throughput(model: str, loss: str, batch_size: int, steps: int, warmup: int) -> dict:
    module, cfg = build(model, loss)
    timer = StepTimer(warmup)
    data = DataLoader(RandomBatches(batch_size * (steps + warmup), cfg["model"]["resolution"]),
                      batch_size=batch_size)
    trainer = L.Trainer(accelerator="cpu", max_epochs=1, logger=False, callbacks=[timer],
                        enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, limit_val_batches=0)
    trainer.fit(module, train_dataloaders=data)
    step_s = statistics.median(timer.times)
    cpu_s = statistics.median(timer.cpu_times)
    # CPU seconds per step are robust to other processes sharing the cores; wall seconds not.
    return {"model": model, "loss": loss, "batch_size": batch_size, "median_step_s": step_s,
            "samples_per_s": batch_size / step_s, "median_step_cpu_s": cpu_s,
            "samples_per_cpu_s": batch_size / cpu_s, "steps_timed": len(timer.times)}


@torch.no_grad()
def inference_latency(model: str, batch_size: int, repeats: int) -> dict:
    module, cfg = build(model, "icgan")
    generator = module.generator.eval()
    r = cfg["model"]["resolution"]
    x, c = torch.zeros(batch_size, r, r, r), torch.zeros(batch_size, CONDITION_DIM)
    generator(x, c)  # warm-up
    times, cpu = [], []
    for _ in range(repeats):
        t, p = time.perf_counter(), time.process_time()
        generator(x, c)
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - p)
    return {"model": model, "batch_size": batch_size, "median_latency_s": statistics.median(times),
            "median_latency_cpu_s": statistics.median(cpu),
            "generator_parameters": count_parameters(generator),
            "critic_parameters": count_parameters(module.critic)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    parser.add_argument("--steps", type=int, default=8)
    parser.add_argument("--only", choices=["train", "infer"], default=None)
    parser.add_argument("--paper-train", action="store_true", help="also time paper training")
    parser.add_argument("--json", default=None, help="write the results here")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    results = {"threads": torch.get_num_threads(), "train": [], "infer": []}
    for loss in ("icgan", "autoencoder") if args.only != "infer" else ():
        results["train"].append(training_throughput("compact", loss, 8, args.steps, warmup=2))
        print(json.dumps(results["train"][-1]))
    if args.paper_train:
        results["train"].append(training_throughput("paper", "icgan", 2, 2, warmup=1))
        print(json.dumps(results["train"][-1]))
    for model in ("compact", "paper") if args.only != "train" else ():
        results["infer"].append(inference_latency(model, 1, repeats=3 if model == "paper" else 10))
        print(json.dumps(results["infer"][-1]))
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(results, handle, indent=1)


if __name__ == "__main__":
    main()
