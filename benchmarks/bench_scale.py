"""Cost growth on this machine (issue 9, item 6) → reports/bench_scale.md (+ .json).

Measures, in one run so the ratios are honest:
1. simulate wall time vs number of samples (`n_jobs=1`), and the same largest run with
   `n_jobs=2` (joblib processes) — FEM + voxelisation + synthetic view per sample;
2. train-step time vs batch size (at a fixed grid) and vs grid resolution (at a fixed batch),
   the `compact` model (or `--model`): the median wall time of a training step after a warm-up
   step, through `defonet.training.train` (no validation in the timed epoch);
3. the data-parallel speed-up of `trainer=ddp` on 2 CPU processes (gloo, 1 thread each) over
   one process with 1 and with 2 threads, same effective batch, each a fresh process running
   the same `train()` (Lightning's launcher starts rank 1 by re-running the worker command).

    python benchmarks/bench_scale.py                 # default: a few minutes on 2 cores
    python benchmarks/bench_scale.py --quick         # a smoke run (~1 min)
    python benchmarks/bench_scale.py --samples 8 16 32 --batches 2 4 8 16 --resolutions 16 32 64

Training data is synthetic (a sagging plank voxelised at each resolution), so the train figures
measure the network and the data path, not the FEM. Timings depend on what else the machine
runs: the report records the load average next to the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable


# -- 1. simulate ------------------------------------------------------------------------------
def bench_simulate(dataset: str, sample_counts: list[int], workdir: Path) -> list[dict]:
    from omegaconf import OmegaConf

    from defonet.config import compose
    from defonet.data.simulate import simulate_dataset

    cfg = OmegaConf.to_container(compose("simulate", [f"dataset={dataset}"]).dataset,
                                 resolve=True)
    cfg["record_timings"] = False
    rows = []
    # A warm-up run pays the one-off costs (imports, first assembly) outside the table.
    simulate_dataset(dict(cfg, n_samples=1), workdir / "sim-warmup", seed=99, progress=False)
    runs = [(n, 1) for n in sample_counts] + [(max(sample_counts), 2)]
    for k, (n, jobs) in enumerate(runs):
        cfg["n_samples"] = n
        out = workdir / f"sim-{n}-{jobs}"
        start = time.perf_counter()
        simulate_dataset(cfg, out, seed=k, n_jobs=jobs, progress=False)
        seconds = time.perf_counter() - start
        rows.append({"dataset": dataset, "n_samples": n, "n_jobs": jobs,
                     "seconds": round(seconds, 2), "s_per_sample": round(seconds / n, 3)})
        print(f"simulate {dataset} n={n} n_jobs={jobs}: {seconds:.1f} s", flush=True)
    return rows


# -- 2. train steps -----------------------------------------------------------------------
def synthetic_dataset(path: Path, resolution: int, n_train: int, n_val: int = 2) -> Path:
    """A plank across the grid sagging by up to ~3 voxels (TSDF + occupancy targets)."""
    from defonet.data.dataset import ConditionField, Sample, write_dataset
    from defonet.geometry.grid import GridSpec

    r = resolution
    fields = [ConditionField("material", "categorical", categories=("plywood", "aluminium")),
              ConditionField("force_n", unit="N"), ConditionField("load_position_m", unit="m")]
    z = np.arange(r) + 0.5
    x = (np.arange(r) + 0.5) / r

    def grids(sag_vox):
        top = r / 2 - sag_vox[:, None, None]
        distance = np.broadcast_to(z[None, None, :] - top, (r, r, r)).copy()
        distance = np.maximum(distance, (top - 2.0) - z[None, None, :])  # 2-voxel thick slab
        distance[:, : r // 4] = 3.0
        distance[:, -r // 4:] = 3.0
        tsdf = np.clip(distance, -3, 3).astype(np.float32)
        fraction = np.clip(0.5 - tsdf, 0, 1).astype(np.float32)
        return tsdf, fraction

    und_tsdf, und_fraction = grids(np.zeros(r))
    view = np.zeros((r, r, r), bool)
    view[:, r // 4: -r // 4, r // 2 - 1] = True
    # Val forces inside the train range (the data module refuses extrapolation).
    forces = [*np.linspace(40, 120, n_train), *np.linspace(60, 100, n_val)]
    samples = []
    for i, force_n in enumerate(forces):
        force_n = float(force_n)
        tsdf, fraction = grids(3.0 * force_n / 120 * np.sin(np.pi * x))
        samples.append(Sample(
            name=f"s{i}", split="train" if i < n_train else "val", input_occupancy=view,
            target_fraction=fraction, target_binary=fraction > 0,
            undeformed_fraction=und_fraction, undeformed_binary=und_fraction > 0,
            condition={"material": "plywood", "force_n": force_n, "load_position_m": 0.3},
            target_tsdf=tsdf, undeformed_tsdf=und_tsdf, meta={"scene": "synthetic"}))
    return write_dataset(path, samples, GridSpec(r, (0.0, 0.0, 0.0), 1.0 / r), fields,
                         samples_per_shard=64)


def train_overrides(dataset: Path, work: Path, model: str, resolution: int, batch: int,
                    batches: int, *extra: str) -> list[str]:
    # One epoch of `batches` steps and no validation: the figure is the optimiser step itself
    # (generator + critic, forward + backward), not checkpointing or evaluation.
    return ["+experiment=bridge", f"model={model}", f"model.resolution={resolution}",
            f"data.path={dataset}", f"data.batch_size={batch}", f"paths.model_dir={work}",
            "logger=none", "trainer.max_epochs=1", f"trainer.limit_train_batches={batches}",
            "trainer.check_val_every_n_epoch=1000", "image_every_n_epochs=0", *extra]


class StepTimer:
    """Lightning callback: wall time of every training batch (the first is warm-up)."""

    def __new__(cls):
        from lightning.pytorch.callbacks import Callback

        class _Timer(Callback):
            def __init__(self):
                self.seconds: list[float] = []
                self.n_parameters = 0
                self._start = 0.0

            def on_train_start(self, trainer, pl_module):
                self.n_parameters = sum(p.numel() for p in pl_module.generator.parameters())

            def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
                self._start = time.perf_counter()

            def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
                self.seconds.append(time.perf_counter() - self._start)

        return _Timer()


def timed_training(overrides: list[str]) -> dict:
    """Train as `src/train.py` would, timing each step; → median step seconds (after warm-up)."""
    import warnings

    from defonet.config import compose
    from defonet.training import train

    timer = StepTimer()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # no validation on purpose: the monitor is missing
        train(compose("train", overrides), extra_callbacks=[timer])
    timed = timer.seconds[1:] or timer.seconds
    return {"step_s": float(np.median(timed)), "steps": len(timer.seconds),
            "n_parameters_g": int(timer.n_parameters)}


def bench_train_steps(model: str, batches: list[int], resolutions: list[int], fixed_res: int,
                      fixed_batch: int, batches_per_run: int, threads: int,
                      workdir: Path) -> list[dict]:
    rows = []
    points = [(fixed_res, b) for b in batches] + [(r, fixed_batch) for r in resolutions
                                                  if r != fixed_res]
    datasets: dict[int, Path] = {}
    for res, batch in points:
        if res not in datasets:
            n = max(batches + [fixed_batch]) * batches_per_run
            datasets[res] = synthetic_dataset(workdir / f"train-data-{res}", res, n)
        timing = timed_training(train_overrides(
            datasets[res], workdir / f"train-{res}-{batch}", model, res, batch, batches_per_run,
            f"trainer.threads={threads}"))
        rows.append({"model": model, "resolution": res, "batch_size": batch,
                     "step_ms": round(1000 * timing["step_s"], 1),
                     "samples_per_s": round(batch / timing["step_s"], 2),
                     "n_parameters_g": timing["n_parameters_g"]})
        print(f"train {model} {res}³ batch {batch}: {rows[-1]['step_ms']} ms/step", flush=True)
    return rows


# -- 3. DDP ---------------------------------------------------------------------------------
def worker(spec_path: Path) -> int:
    """`--worker SPEC.json`: one timed training in this process (Lightning's DDP launcher
    re-runs this same command line for rank 1); rank 0 writes the result."""
    spec = json.loads(spec_path.read_text())
    result = timed_training(spec["overrides"])
    if int(os.environ.get("LOCAL_RANK", "0")) == 0:
        write_atomic(Path(spec["result"]), json.dumps(result))
    return 0


def bench_ddp(model: str, resolution: int, batch: int, batches_per_run: int,
              workdir: Path) -> dict:
    dataset = synthetic_dataset(workdir / f"ddp-data-{resolution}", resolution,
                                batch * batches_per_run)
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONWARNINGS="ignore",
               DEFONET_ACCELERATOR="cpu")
    runs = {
        "1 process, 1 thread": (batch, ["trainer.threads=1"]),
        "1 process, 2 threads": (batch, ["trainer.threads=2"]),
        "2 processes (ddp), 1 thread each": (batch // 2, ["trainer=ddp", "trainer.threads=1"]),
    }
    rates = {}
    for k, (label, (per_process, extra)) in enumerate(runs.items()):
        spec = workdir / f"ddp-spec-{k}.json"
        result = workdir / f"ddp-result-{k}.json"
        spec.write_text(json.dumps({"result": str(result), "overrides": train_overrides(
            dataset, workdir / f"ddp-run-{k}", model, resolution, per_process, batches_per_run,
            *extra)}))
        proc = subprocess.run([PYTHON, str(Path(__file__).resolve()), "--worker", str(spec)],
                              cwd=workdir, env=env, capture_output=True, text=True,
                              timeout=1800)
        if proc.returncode != 0:
            raise SystemExit(f"bench_scale: {label} failed: {proc.stderr.strip()[-500:]}")
        step_s = json.loads(result.read_text())["step_s"]
        rates[label] = batch / step_s  # the effective batch per step, both setups
        print(f"ddp bench {label}: {rates[label]:.2f} samples/s", flush=True)
    *singles, ddp = rates.values()
    return {"model": model, "resolution": resolution, "effective_batch": batch,
            "samples_per_s": {k: round(v, 2) for k, v in rates.items()},
            "speedup": round(ddp / max(singles), 2)}


# -- report ---------------------------------------------------------------------------------
def markdown(results: dict) -> str:
    env = results["environment"]
    lines = ["# Scale benchmark (`benchmarks/bench_scale.py`)", "",
             f"{env.get('cpu', str(env['cpu_count']) + ' CPUs')}, {env['platform']}, "
             f"Python {env['python']}, "
             f"torch {env['torch']}; load average at start {env['load_start']}, "
             f"at end {env['load_end']}; total {results['seconds']:.0f} s.", ""]
    lines += ["## Simulate time vs number of samples", "",
              "| dataset | samples | n_jobs | wall s | s / sample |", "|---|---|---|---|---|"]
    lines += [f"| {r['dataset']} | {r['n_samples']} | {r['n_jobs']} | {r['seconds']} | "
              f"{r['s_per_sample']} |" for r in results["simulate"]]
    lines += ["", "## Train-step time vs batch size and grid resolution", "",
              "Median wall time of one optimiser step (generator + critic, forward + backward),",
              "after a warm-up step.", "",
              "| model | grid | batch | ms / step | samples / s | generator params |",
              "|---|---|---|---|---|---|"]
    lines += [f"| {r['model']} | {r['resolution']}³ | {r['batch_size']} | {r['step_ms']} | "
              f"{r['samples_per_s']} | {r['n_parameters_g']:,} |" for r in results["train"]]
    ddp = results.get("ddp")
    if ddp:
        lines += ["", "## DDP speed-up on 2 CPU processes (gloo)", "",
                  f"{ddp['model']} model, {ddp['resolution']}³, effective batch "
                  f"{ddp['effective_batch']}.", "", "| setup | samples / s |", "|---|---|"]
        lines += [f"| {k} | {v} |" for k, v in ddp["samples_per_s"].items()]
        lines += ["", f"Speed-up over the faster single-process setup: **{ddp['speedup']}×**."]
    return "\n".join(lines) + "\n"


def write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="a smoke run (~1 min)")
    p.add_argument("--dataset", default="tiny", help="simulate config (conf/dataset/NAME)")
    p.add_argument("--samples", type=int, nargs="+", default=None)
    p.add_argument("--model", default="compact")
    p.add_argument("--batches", type=int, nargs="+", default=None)
    p.add_argument("--resolutions", type=int, nargs="+", default=None)
    p.add_argument("--fixed-resolution", type=int, default=32)
    p.add_argument("--fixed-batch", type=int, default=4)
    p.add_argument("--batches-per-run", type=int, default=None)
    # 1: intra-op threads degrade badly when other jobs share the cores (see the DDP table).
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--no-ddp", action="store_true")
    p.add_argument("--out", type=Path, default=ROOT / "reports" / "bench_scale.md")
    p.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    quick = args.quick
    args.samples = args.samples or ([2, 4] if quick else [4, 8, 16])
    args.batches = args.batches or ([2, 4] if quick else [2, 4, 8])
    args.resolutions = args.resolutions or ([16, 32] if quick else [16, 32, 64])
    args.batches_per_run = args.batches_per_run or (3 if quick else 6)
    if args.fixed_batch % 2:
        p.error("--fixed-batch must be even (DDP splits it over 2 processes)")
    return args


def main(argv=None) -> int:
    import torch

    args = parse_args(argv)
    if args.worker is not None:
        return worker(args.worker)
    start = time.perf_counter()
    from defonet import hardware

    results = {"environment": {"cpu_count": os.cpu_count(), "cpu": hardware.describe_cpu(),
                               "platform": platform.platform(),
                               "python": platform.python_version(), "torch": torch.__version__,
                               "load_start": [round(v, 1) for v in os.getloadavg()]}}
    with tempfile.TemporaryDirectory(prefix="bench_scale-") as tmp:
        workdir = Path(tmp)
        results["simulate"] = bench_simulate(args.dataset, args.samples, workdir)
        results["train"] = bench_train_steps(args.model, args.batches, args.resolutions,
                                             args.fixed_resolution, args.fixed_batch,
                                             args.batches_per_run, args.threads, workdir)
        if not args.no_ddp:
            results["ddp"] = bench_ddp(args.model, args.fixed_resolution, args.fixed_batch,
                                       args.batches_per_run, workdir)
    results["environment"]["load_end"] = [round(v, 1) for v in os.getloadavg()]
    results["seconds"] = time.perf_counter() - start
    text = markdown(results)
    print(text)
    write_atomic(args.out, text)
    write_atomic(args.out.with_suffix(".json"), json.dumps(results, indent=1) + "\n")
    print(f"wrote {args.out} and {args.out.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    from defonet.errors import run_guarded

    raise SystemExit(run_guarded(main, program="bench_scale"))
