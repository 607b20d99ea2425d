"""Cost growth on this machine → reports/bench_scale.md (+ .json); docs/scaling.md reads it.

Measures, in one run so the ratios are honest:
1. FEM samples/s vs dataset size (50, 200, 800 bridge samples) serially in one process and on
   a Dask cluster of 1 and 2 worker processes (`distributed.LocalCluster`: the real scheduler,
   tasks travel to worker processes as they would to other hosts) — FEM + voxelisation +
   synthetic view per sample, each dataset checked byte-identical to the serial one;
2. train-step time vs batch size (at a fixed grid) and vs grid resolution (at a fixed batch),
   the `compact` model (or `--model`): the median wall time of a training step after a warm-up
   step, through `defonet.training.train` (no validation in the timed epoch);
3. the data-parallel speed-up of `trainer=ddp` on 2 CPU processes (gloo, 1 thread each) over
   one process with 1 and with 2 threads, same effective batch, each a fresh process running
   the same `train()` (Lightning's launcher starts rank 1 by re-running the worker command).

    python benchmarks/bench_scale.py                 # default: a few minutes on 2 cores
    python benchmarks/bench_scale.py --quick         # a smoke run (~1 min)
    python benchmarks/bench_scale.py --samples 50 200 --workers 1 2 --batches 2 4 8 16

Training data is synthetic (a sagging plank voxelised at each resolution), so the train figures
measure the network and the data path, not the FEM. Timings depend on what else the machine
runs: the report records the load average next to the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable


# -- 1. simulate ------------------------------------------------------------------------------
def bench_simulate(dataset: str, sample_counts: list[int], worker_counts: list[int],
                   workdir: Path) -> list[dict]:
    from distributed import LocalCluster
    from omegaconf import OmegaConf

    from defonet.config import compose
    from defonet.data.cluster import fem_backend
    from defonet.data.simulate import simulate_dataset

    cfg = OmegaConf.to_container(compose("simulate", [f"dataset={dataset}"]).dataset,
                                 resolve=True)
    cfg["record_timings"] = False  # per-sample timings would make the bytes differ
    # A warm-up run pays the one-off costs (imports, first assembly) outside the table.
    # (the smallest size: a dataset holds at least its fixed cases, 12 for the bridge)
    warm_n = min(sample_counts)
    simulate_dataset(dict(cfg, n_samples=warm_n), workdir / "sim-warmup", seed=99, progress=False)
    serial: dict[int, Path] = {}

    def timed(n: int, engine: str, workers: int, n_jobs: int) -> dict:
        out = workdir / f"sim-{engine}-{workers}-{n}"
        start = time.perf_counter()
        simulate_dataset(dict(cfg, n_samples=n), out, seed=0, n_jobs=n_jobs, progress=False)
        seconds = time.perf_counter() - start
        identical = None
        if engine == "serial":
            serial[n] = out
        else:
            identical = _folder_bytes(out) == _folder_bytes(serial[n])
            shutil.rmtree(out)
        row = {"dataset": dataset, "engine": engine, "workers": workers, "n_samples": n,
               "seconds": round(seconds, 2), "samples_per_s": round(n / seconds, 2),
               "identical_to_serial": identical}
        print(f"simulate {dataset} n={n} {engine} x{workers}: {seconds:.1f} s", flush=True)
        return row

    rows = [timed(n, "serial", 1, 1) for n in sample_counts]
    for workers in worker_counts:
        with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                          dashboard_address=":0") as cluster, \
                fem_backend("dask", cluster.scheduler_address, -1, 30):
            # the workers import the package and compile the kernels once, outside the table
            simulate_dataset(dict(cfg, n_samples=warm_n), workdir / f"sim-warm-{workers}",
                             seed=99, n_jobs=-1, progress=False)
            rows += [timed(n, "dask", workers, -1) for n in sample_counts]
    return rows


def _folder_bytes(root: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(root.iterdir())}


def driver_cost(dataset: str, n_samples: int, workdir: Path) -> dict:
    """What one sample costs the process that collects them (the driver, on a cluster): its
    unpickling as it arrives and its share of compressing and writing the shards — next to
    what the worker spends on it. The driver's rate caps a cluster of any size."""
    import pickle

    from omegaconf import OmegaConf

    from defonet.config import compose
    from defonet.data import simulate as sim
    from defonet.data.dataset import write_dataset

    cfg = OmegaConf.to_container(compose("simulate", [f"dataset={dataset}"]).dataset,
                                 resolve=True)
    cfg.update(record_timings=False, n_samples=n_samples)
    grid, view = sim.grid_from_config(cfg), sim.view_from_config(cfg)
    truncation = float(cfg["truncation_voxels"])
    paths = sim.plan_paths(cfg, 0)
    start = time.perf_counter()
    samples = [s for p in paths for s in sim.simulate_path(p, grid, view, truncation, False)]
    worker_s = time.perf_counter() - start
    blobs = [pickle.dumps(s, protocol=5) for s in samples]
    start = time.perf_counter()
    arrived = [pickle.loads(b) for b in blobs]
    unpickle_s = time.perf_counter() - start
    start = time.perf_counter()
    write_dataset(workdir / "driver-cost", arrived, grid, sim.condition_fields(cfg),
                  provenance={}, samples_per_shard=int(cfg["samples_per_shard"]))
    write_s = time.perf_counter() - start
    n = len(samples)
    driver_ms = 1000 * (unpickle_s + write_s) / n
    return {"n_samples": n, "worker_ms_per_sample": round(1000 * worker_s / n, 1),
            "sample_mb": round(len(blobs[0]) / 1e6, 1), "driver_ms_per_sample": round(driver_ms, 1),
            "driver_cap_samples_per_s": round(1000 / driver_ms, 1)}


def extrapolation(rows: list[dict], driver: dict, cores: int) -> dict:
    """A straight line from the largest measured Dask run to `cores` workers — the per-worker
    rate × cores — capped by the driver's own rate (labelled as a guess: not measured)."""
    dask = [r for r in rows if r["engine"] == "dask"]
    largest = max(r["n_samples"] for r in dask)
    rate = {r["workers"]: r["samples_per_s"] for r in dask if r["n_samples"] == largest}
    fewest = min(rate)  # the fewest workers share the cores least with the driver
    linear_per_worker = rate[fewest] / fewest
    return {"cores": cores, "n_samples": largest,
            "per_worker_samples_per_s": round(linear_per_worker, 2),
            "linear_samples_per_s": round(linear_per_worker * cores, 1),
            "driver_cap_samples_per_s": driver["driver_cap_samples_per_s"],
            "samples_per_s": round(min(linear_per_worker * cores,
                                       driver["driver_cap_samples_per_s"]), 1)}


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


def training_flops_per_sample(model: str, resolution: int) -> dict:
    """Forward FLOPs of the generator and the critic on one sample (torch's FLOP counter), and
    the training FLOPs per sample they imply: backward ≈ 2 × forward, so a generator update is
    3 × (G + D) (its adversarial term runs the critic) and each critic update 3 × 2D for the
    real and fake scores plus ≈ 3D for the gradient penalty's interpolates (an estimate: the
    lazy penalty runs less often)."""
    import torch
    from omegaconf import OmegaConf
    from torch.utils.flop_counter import FlopCounterMode

    from defonet.config import compose
    from defonet.models.icgan import IcGAN

    cfg = compose("train", ["+experiment=bridge", f"model={model}",
                            f"model.resolution={resolution}"])
    plain = {k: OmegaConf.to_container(cfg[k], resolve=True) for k in ("model", "loss", "optim")}
    condition_dim = 3
    module = IcGAN(plain["model"], plain["loss"], plain["optim"], condition_dim=condition_dim)
    occupancy = torch.zeros(1, resolution, resolution, resolution)
    condition = torch.zeros(1, condition_dim)
    with torch.no_grad():
        with FlopCounterMode(display=False) as counted_g:
            out = module.generator(occupancy, condition)
        fake = module._fake_channels(out)
        with FlopCounterMode(display=False) as counted_d:
            module._score(occupancy, fake, condition)
    g, d = counted_g.get_total_flops(), counted_d.get_total_flops()
    steps = int(cfg.loss.critic_steps)
    return {"model": model, "resolution": resolution, "generator_gflop": _sig(g / 1e9),
            "critic_gflop": _sig(d / 1e9), "critic_steps": steps,
            "train_gflop_per_sample": _sig((3 * (g + d) + steps * 9 * d) / 1e9)}


def _sig(value: float, digits: int = 3) -> float:
    return float(f"{value:.{digits}g}")


def gpu_extrapolation(train_rows: list[dict], flops: dict[str, dict], gpu_tflops: float) -> dict:
    """The paper-size model's training rate on a GPU sustaining `gpu_tflops`, next to the
    measured CPU rate of the same estimate (an extrapolation: no GPU was measured)."""
    cpu_model, paper = flops["cpu"], flops["paper"]
    measured = [r for r in train_rows if r["model"] == cpu_model["model"]
                and r["resolution"] == cpu_model["resolution"]]
    best = max(measured, key=lambda r: r["samples_per_s"])
    achieved = best["samples_per_s"] * cpu_model["train_gflop_per_sample"]
    return {"cpu_model": cpu_model["model"], "cpu_batch": best["batch_size"],
            "cpu_samples_per_s": best["samples_per_s"], "cpu_achieved_gflop_s": round(achieved, 1),
            "gpu_tflops": gpu_tflops,
            "paper_samples_per_s": round(gpu_tflops * 1e3 / paper["train_gflop_per_sample"], 1),
            "paper_on_this_cpu_s_per_sample": round(paper["train_gflop_per_sample"] / achieved, 1)}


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
    lines += ["## FEM samples/s vs dataset size and Dask workers", "",
              "Bridge samples (FEM + voxelisation + synthetic view); `serial` = one process,",
              "`dask` = a LocalCluster of that many worker processes, 1 thread each.", "",
              "| engine | workers | samples | wall s | samples / s | bytes = serial |",
              "|---|---|---|---|---|---|"]
    lines += [f"| {r['engine']} | {r['workers']} | {r['n_samples']} | {r['seconds']} | "
              f"{r['samples_per_s']} | "
              f"{'—' if r['identical_to_serial'] is None else r['identical_to_serial']} |"
              for r in results["simulate"]]
    driver, guess = results.get("fem_driver"), results.get("fem_extrapolation")
    if driver:
        lines += ["", f"Where a sample's time goes ({driver['n_samples']} samples in one process): "
                  f"the worker's FEM + voxelisation + view {driver['worker_ms_per_sample']} ms; "
                  f"the driver's unpickling of its {driver['sample_mb']} MB of grids and its "
                  f"share of compressing and writing the shards {driver['driver_ms_per_sample']}"
                  f" ms, so one driver takes at most **{driver['driver_cap_samples_per_s']} "
                  "samples/s** however many workers feed it. On this 2-core machine the driver "
                  "and the workers share the cores (plus Dask's transfer of each sample), so a "
                  "second worker cannot add throughput here."]
    if guess:
        lines += ["", f"**Extrapolation, not measured:** {guess['cores']} Dask workers at the "
                  f"1-worker rate ({guess['per_worker_samples_per_s']} samples/s each) would "
                  f"give {guess['linear_samples_per_s']} samples/s, but one driver caps them at "
                  f"≈ **{guess['samples_per_s']} samples/s** ({guess['n_samples']}-sample runs)."
                  " Past that, the FEM scales by running several `simulate.py` drivers on "
                  "disjoint seeds or dataset parts."]
    lines += ["", "## Train-step time vs batch size and grid resolution", "",
              "Median wall time of one optimiser step (generator + critic, forward + backward),",
              "after a warm-up step.", ""]
    lines += _table(["model", "grid", "batch", "ms / step", "samples / s", "generator params"],
                    [[r["model"], f"{r['resolution']}³", r["batch_size"], r["step_ms"],
                      r["samples_per_s"], f"{r['n_parameters_g']:,}"] for r in results["train"]])
    ddp = results.get("ddp")
    if ddp:
        lines += ["", "## DDP speed-up on 2 CPU processes (gloo)", "",
                  f"{ddp['model']} model, {ddp['resolution']}³, effective batch "
                  f"{ddp['effective_batch']}.", "", "| setup | samples / s |", "|---|---|"]
        lines += [f"| {k} | {v} |" for k, v in ddp["samples_per_s"].items()]
        lines += ["", f"Speed-up over the faster single-process setup: **{ddp['speedup']}×**."]
    flops, gpu = results.get("flops"), results.get("gpu_extrapolation")
    if flops and gpu:
        lines += ["", "## Training FLOPs and the paper-size model on a GPU", "",
                  "Forward FLOPs per sample from torch's FLOP counter; training FLOPs per",
                  "sample estimated as 3 × (G + D) + critic_steps × 9 × D.", ""]
        lines += _table(["model", "grid", "generator GFLOP", "critic GFLOP",
                         "training GFLOP / sample"],
                        [[f["model"], f"{f['resolution']}³", f["generator_gflop"],
                          f["critic_gflop"], f["train_gflop_per_sample"]] for f in flops.values()])
        lines += ["", f"Measured here: {gpu['cpu_model']} at batch {gpu['cpu_batch']}, "
                  f"{gpu['cpu_samples_per_s']} samples/s ≈ {gpu['cpu_achieved_gflop_s']} GFLOP/s "
                  f"achieved; the paper-size model would take ≈ "
                  f"{gpu['paper_on_this_cpu_s_per_sample']} s per training sample on this CPU.",
                  "", f"**Extrapolation, not measured:** on a GPU sustaining {gpu['gpu_tflops']} "
                  f"TFLOP/s, the paper-size model trains at ≈ **{gpu['paper_samples_per_s']} "
                  "samples/s** (a linear FLOP count; memory traffic and small batches lower it)."]
    return "\n".join(lines) + "\n"


def _table(headers: list[str], rows: list[list]) -> list[str]:
    """A markdown table's lines."""
    return ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers),
            *("| " + " | ".join(str(cell) for cell in row) + " |" for row in rows)]


def write_atomic(path: Path, text: str) -> None:
    from defonet.outputs import write_text_atomic

    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, text)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="a smoke run (~1 min)")
    p.add_argument("--dataset", default="bridge", help="simulate config (conf/dataset/NAME)")
    p.add_argument("--samples", type=int, nargs="+", default=None)
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2],
                   help="Dask worker processes per cluster run")
    p.add_argument("--cluster-cores", type=int, default=64,
                   help="the cluster size the FEM rate is extrapolated to")
    p.add_argument("--model", default="compact")
    p.add_argument("--batches", type=int, nargs="+", default=None)
    p.add_argument("--resolutions", type=int, nargs="+", default=None)
    p.add_argument("--fixed-resolution", type=int, default=32)
    p.add_argument("--fixed-batch", type=int, default=4)
    p.add_argument("--batches-per-run", type=int, default=None)
    # 1: intra-op threads degrade badly when other jobs share the cores (see the DDP table).
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--no-ddp", action="store_true")
    # an assumption, stated in the report: ~10-30 % of a modern GPU's dense bf16/TF32 peak
    p.add_argument("--gpu-tflops", type=float, default=100.0,
                   help="sustained TFLOP/s assumed for the paper-size GPU extrapolation")
    p.add_argument("--out", type=Path, default=ROOT / "reports" / "bench_scale.md")
    p.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    quick = args.quick
    args.samples = args.samples or ([12, 24] if quick else [50, 200, 800])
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
        results["simulate"] = bench_simulate(args.dataset, args.samples, args.workers, workdir)
        results["fem_driver"] = driver_cost(args.dataset, min(args.samples), workdir)
        results["fem_extrapolation"] = extrapolation(results["simulate"], results["fem_driver"],
                                                     args.cluster_cores)
        results["train"] = bench_train_steps(args.model, args.batches, args.resolutions,
                                             args.fixed_resolution, args.fixed_batch,
                                             args.batches_per_run, args.threads, workdir)
        if not args.no_ddp:
            results["ddp"] = bench_ddp(args.model, args.fixed_resolution, args.fixed_batch,
                                       args.batches_per_run, workdir)
    top = max(args.resolutions)
    results["flops"] = {"cpu": training_flops_per_sample(args.model, top),
                        "paper": training_flops_per_sample("paper", 64)}
    results["gpu_extrapolation"] = gpu_extrapolation(results["train"], results["flops"],
                                                     args.gpu_tflops)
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
