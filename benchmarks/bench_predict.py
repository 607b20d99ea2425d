"""Prediction latency vs the FEM, on this CPU (issue 7, item 4) → reports/benchmark.md.

Measures, in one run on one machine, so the ratios are honest:
- the generator's latency at batch 1 and throughput at batch 16 for `compact` and `paper`
  (paper: few reps on CPU; it is a GPU model), at 64³;
- latency changes towards the ≤ 10 ms goal: channels-last, torch.compile, bf16 autocast,
  int8 (dynamic, Linear layers), fewer full-resolution channels, ONNX Runtime;
- the ONNX export checked against PyTorch (max |Δ| ≤ 1e-4) and timed;
- the FEM solve time for the same bridge scene, and the end-to-end `Predictor.predict` path
  (depth image → grid → network → readout) when a checkpoint is given.

Numeric variants are compared with the fp32 output of the same weights: max |Δ TSDF| in voxels
and the share of voxels whose occupancy flips. That is the accuracy effect of the numeric change
itself; an architecture change (fewer channels) needs retraining, so its accuracy is NOT
re-measured here unless a checkpoint of that architecture is given.

    python benchmarks/bench_predict.py [--checkpoint models/bridge/generator.pt] [--threads 2]
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from defonet import hardware
from defonet.models.generator import Generator, GeneratorSpec, count_parameters

ROOT = Path(__file__).resolve().parents[1]

CONDITION_DIM = 12


class PrimaryOutput(torch.nn.Module):
    """The generator with one tensor out (what ONNX and torch.compile see)."""

    def __init__(self, generator: Generator):
        super().__init__()
        self.generator = generator
        self.key = "tsdf" if generator.spec.tsdf_head else "logits"

    def forward(self, occupancy, condition):  # the one head a prediction reads, as Predictor
        return self.generator(occupancy, condition, (self.key,))[self.key]


def model_spec(name: str) -> dict:
    """The generator options of conf/model/<name>.yaml (compact, slim, paper), composed by Hydra
    as training composes them, so the benchmark times the networks the configs train."""
    from omegaconf import OmegaConf

    from defonet.config import compose

    return OmegaConf.to_container(compose("train", [f"model={name}"]).model.generator)


def build(spec: dict, resolution: int = 64) -> Generator:
    torch.manual_seed(0)
    model = {"resolution": resolution, "generator": spec}
    return Generator(GeneratorSpec.from_config(model, CONDITION_DIM)).eval()


def plank_input(batch: int, resolution: int = 64) -> torch.Tensor:
    """A partial view of a plank: its top layer of voxels (what a depth view gives)."""
    x = torch.zeros(batch, 1, resolution, resolution, resolution)
    r = resolution
    x[:, :, r // 16: r - r // 16, 3 * r // 8: 5 * r // 8, r // 2] = 1.0
    return x


def conditions(batch: int) -> torch.Tensor:
    return torch.rand(batch, CONDITION_DIM, generator=torch.Generator().manual_seed(1))


def timed_ms(fn, reps: int, warmup: int = 3, budget_s: float = 12.0) -> dict:
    """Median / min wall time in ms over `reps` calls (fewer if the budget runs out)."""
    for _ in range(max(warmup, 0)):
        fn()
    times = []
    start = time.perf_counter()
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        times.append(1e3 * (time.perf_counter() - t))
        if time.perf_counter() - start > budget_s:
            break
    return {"median_ms": statistics.median(times), "min_ms": min(times), "reps": len(times)}


def compare(reference: torch.Tensor, output: torch.Tensor) -> dict:
    ref, out = reference.float(), output.float()
    return {"max_abs_tsdf_vox": float((ref - out).abs().max()),
            "occupancy_flips": float(((ref < 0.5) != (out < 0.5)).float().mean())}


def bench_torch(name: str, module, batch1, batch16, reps: int, reference=None,
                autocast: bool = False, channels_last: bool = False, warmup: int = 3,
                reps16: int | None = None) -> dict:
    run = torch_runner(module, autocast=autocast, channels_last=channels_last)
    row = {"variant": name}
    row["batch1"] = timed_ms(lambda: run(*batch1), reps, warmup=warmup)
    reps16 = max(2, reps // 8) if reps16 is None else reps16
    row["batch16"] = timed_ms(lambda: run(*batch16), reps16, warmup=min(warmup, 1))
    if reference is not None:
        row.update(compare(reference, run(*batch1)))
    return row


def onnx_bytes(module, batch1) -> tuple[bytes, float]:
    """The module exported to ONNX (opset 17, batch axis dynamic) and the export's seconds."""
    from defonet.models.generator import Generator

    buffer = io.BytesIO()
    # The export traces with gradients on, where the generator's full-resolution level would
    # run its trainable matrix-product form (a custom autograd function the tracer does not
    # follow): export the plain transposed convolution, the same function.
    generators = [m for m in module.modules() if isinstance(m, Generator)]
    own = [g.subpixel_head for g in generators]
    t = time.perf_counter()
    try:
        for generator in generators:
            generator.subpixel_head = False
        torch.onnx.export(module, batch1, buffer, dynamo=False, opset_version=17,
                          input_names=["occupancy", "condition"], output_names=["output"],
                          dynamic_axes={"occupancy": {0: "batch"}, "condition": {0: "batch"},
                                        "output": {0: "batch"}})
    finally:
        for generator, setting in zip(generators, own):
            generator.subpixel_head = setting
    return buffer.getvalue(), time.perf_counter() - t


def onnx_session(module, batch1, threads: int):
    model, export_s = onnx_bytes(module, batch1)
    return session_of(model, threads), export_s, len(model)


#: The ONNX Runtime static int8 row's name: a quantised network, so not held to the engines'
#: fp32 tolerance (its accuracy is in the accuracy table).
STATIC_INT8 = "ONNX Runtime static int8"


def onnx_int8_session(module, batch1, calibration, threads: int):
    """An ONNX Runtime session of the module quantised to static int8 (QDQ, int8 weights per
    output channel, uint8 activations with ranges from `calibration`, a list of
    (occupancy, condition) tensor pairs), and the quantisation's seconds."""
    from onnxruntime.quantization import (
        CalibrationDataReader,
        QuantFormat,
        QuantType,
        quantize_static,
    )

    class Calibration(CalibrationDataReader):
        def __init__(self):
            self.feeds = iter({"occupancy": x.numpy(), "condition": c.numpy()}
                              for x, c in calibration)

        def get_next(self):
            return next(self.feeds, None)

    model, _ = onnx_bytes(module, batch1)
    with tempfile.TemporaryDirectory() as folder:
        fp32, int8 = Path(folder) / "fp32.onnx", Path(folder) / "int8.onnx"
        fp32.write_bytes(model)
        t = time.perf_counter()
        quantize_static(str(fp32), str(int8), Calibration(), quant_format=QuantFormat.QDQ,
                        per_channel=True, activation_type=QuantType.QUInt8,
                        weight_type=QuantType.QInt8)
        quantise_s = time.perf_counter() - t
        quantised = int8.read_bytes()
    return session_of(quantised, threads), quantise_s


def session_of(model: bytes, threads: int):
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    # every graph rewrite ORT has (its default, stated: fusions and layout changes included)
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(model, options, providers=["CPUExecutionProvider"])


def openvino_request(module, batch1, threads: int, hint: str):
    """An OpenVINO CPU infer request for the module (read from its ONNX export), fp32
    throughout (no bf16 / f16 downcast on CPUs that have them), `threads` threads, one stream;
    `hint` is OpenVINO's PERFORMANCE_HINT (LATENCY or THROUGHPUT). None without openvino
    (`pip install ".[engines]"`)."""
    try:
        import openvino as ov
    except ImportError:
        return None
    core = ov.Core()
    model, _ = onnx_bytes(module, batch1)
    compiled = core.compile_model(core.read_model(model), "CPU", {
        "INFERENCE_NUM_THREADS": threads, "NUM_STREAMS": 1, "PERFORMANCE_HINT": hint,
        "INFERENCE_PRECISION_HINT": "f32"})
    return compiled.create_infer_request()


def bench_fem(reps: int) -> dict:
    """FEM solve times. `cold`: the first solve of a body in this process (mesh, assembly,
    factorisation): what a robot meeting a new bridge pays. `warm`: later solves of the same
    body under another load, which physics.fem serves from its cached factorisation (planks
    and the linear foam patch; the wheel in hyperfoam has none: each solve is a load path)."""
    from defonet.physics.fem import solve
    from defonet.physics.loads import robot_weight_n, wheel_force_n
    from defonet.physics.scenes import BridgeScene, PressurePatchFoamScene, WheelOnFoamScene

    cases = {  # name: (scene for rep k, whether later solves reuse a factorisation)
        "bridge 0.6 m plywood, 5 kg at 0.3 m": (lambda k: BridgeScene(
            0.6, 0.3, 0.006, "plywood", robot_weight_n(5.0) * (1 + 0.01 * k), 0.3), True),
        # the foam dataset's physics (conf/dataset/foam.yaml): the rigid castor pressed into an
        # 8 cm hyperfoam board, finite strain, from no load to the given force
        "foam 8 cm, castor 5 kg, rigid wheel in hyperfoam (the foam dataset's)": (
            lambda k: WheelOnFoamScene(0.4, 0.4, 0.08, "pu_foam_soft", "castor",
                                       wheel_force_n("castor", 5.0) * (1 + 0.01 * k), 0.2),
            False),
        "foam 5 cm, castor 5 kg, small-strain pressure patch (no dataset's)": (
            lambda k: PressurePatchFoamScene(
                0.3, 0.3, 0.05, "pu_foam_soft", wheel_force_n("castor", 5.0) * (1 + 0.01 * k),
                0.15, wheel="castor"), True),
    }
    out = {}
    for name, (scene_for, cached) in cases.items():
        times, first = [], None
        for k in range(reps if cached else 1):
            t = time.perf_counter()
            solution = solve(scene_for(k))
            times.append(1e3 * (time.perf_counter() - t))
            first = first or solution
        out[name] = {"cold_ms": times[0], "min_ms": times[0],
                     "warm_ms": min(times[1:]) if len(times) > 1 else float("nan"),
                     "n_unknowns": int(first.n_unknowns),
                     "max_deflection_mm": 1e3 * float(first.max_deflection_m)}
    return out


def random_checkpoint(folder: Path, name: str = "compact") -> Path:
    """A 64³ generator.pt of conf/model/<name>.yaml on the bridge dataset's grid (random
    weights, seeded: latency does not depend on them)."""
    import yaml

    from defonet.data.conditions import build_encoder
    from defonet.data.dataset import ConditionField
    from defonet.geometry.grid import GridSpec
    from defonet.models.checkpoint import save_generator
    from defonet.models.generator import build_generator
    from defonet.physics.loads import robot_weight_n

    dataset_cfg = ROOT / "conf" / "dataset" / "bridge.yaml"
    grid_cfg = {"resolution": 64, "origin_m": [-0.0225, -0.3225, -0.3225], "pitch_m": 0.01}
    if dataset_cfg.is_file():
        grid_cfg = (yaml.safe_load(dataset_cfg.read_text()) or {}).get("grid", grid_cfg)
    grid = GridSpec.from_dict(grid_cfg)
    fields = [ConditionField("material", "categorical", "", ("plywood", "aluminium")),
              ConditionField("force_n", "continuous", "N"),
              ConditionField("load_position_m", "continuous", "m")]
    encoder = build_encoder("continuous", fields,
                            np.array([[0, robot_weight_n(0.0), 0.05], [1, 300.0, 0.55]]))
    spec = model_spec(name)
    model_cfg = {"name": name, "resolution": 64,
                 "generator": {**spec, "channels": list(spec["channels"])}}
    torch.manual_seed(0)
    generator = build_generator(model_cfg, encoder.dim)
    return save_generator(folder / "generator.pt", generator, model_cfg=model_cfg,
                          encoder=encoder, grid=grid, output_kind="tsdf",
                          condition_fields=fields, extra={"benchmark": True})


def bench_predictor(checkpoint: Path, reps: int) -> dict:
    """End-to-end Predictor.predict on a 640×480 depth image of the 0.6 m bridge."""
    from defonet.geometry.camera import PinholeCamera
    from defonet.geometry.depth import render_depth
    from defonet.physics.loads import robot_weight_n
    from defonet.physics.scenes import BridgeScene
    from defonet.predictor import Predictor

    out = {"checkpoint": str(checkpoint), "reps": reps}
    scene = BridgeScene(0.6, 0.3, 0.006, "plywood", robot_weight_n(5.0), 0.3)
    camera = PinholeCamera.kinect(position_m=(0.3, -0.9, 0.45), target_m=(0.3, 0.0, 0.0))
    depth = render_depth(scene.undeformed_mesh(), camera)
    runs = {}
    for precision in ("fp32", "bf16"):
        predictor = Predictor.from_checkpoint(checkpoint, precision=precision)
        codes = {c.field.name: c for c in predictor.loaded.encoder.codes}
        material = predictor.condition_fields[0].categories[0]
        kwargs = dict(material=material, force_n=codes["force_n"].high,
                      load_position_m=(codes["load_position_m"].low
                                       + codes["load_position_m"].high) / 2,
                      roi=((-0.01, -0.2, -0.05), (0.61, 0.2, 0.01)))
        runs[precision] = (predictor, kwargs)
    # Each precision in its own block, as a robot calls one in a loop: interleaved with the
    # emulated bf16 calls (25x slower on AVX2), every fp32 call started cache-cold (its network
    # stage 14.9 ms against 9.9 ms for the same network timed alone in one run).
    # The fp32 block also times the bare network (the loaded generator on the same grid and
    # condition, nothing around it) after every call: a network stage slower than that says
    # the Predictor costs something, one as slow says the machine was slow in those seconds.
    for precision, (predictor, kwargs) in runs.items():
        for _ in range(3):  # warm-up
            predictor.predict(depth, camera, **kwargs)
        bare = bare_network(predictor, depth, camera, kwargs) if precision == "fp32" else None
        stages, bare_ms = [], []
        for _ in range(reps):
            stages.append(predictor.predict(depth, camera, **kwargs).timings_ms)
            if bare is not None:
                started = time.perf_counter()
                bare()
                bare_ms.append(1e3 * (time.perf_counter() - started))
        out[precision] = {k: min(s[k] for s in stages) for k in stages[0]}
        if bare_ms:
            out[precision]["bare_network"] = min(bare_ms)
    out["auto"] = auto_choice(checkpoint)
    return out


def auto_choice(checkpoint: Path) -> dict:
    """What `--precision auto` picks for this checkpoint here, measured now: its probe runs in
    an empty cache folder, so no choice cached by an earlier run (another torch, another load
    on the machine) stands in for this run's measurement."""
    from defonet.predictor import Predictor

    with tempfile.TemporaryDirectory(prefix="defonet-bench-cache-") as folder:
        previous = os.environ.get("DEFONET_CACHE_DIR")
        os.environ["DEFONET_CACHE_DIR"] = folder
        try:
            started = time.perf_counter()
            predictor = Predictor.from_checkpoint(checkpoint)
            seconds = time.perf_counter() - started
        finally:
            if previous is None:
                os.environ.pop("DEFONET_CACHE_DIR", None)
            else:
                os.environ["DEFONET_CACHE_DIR"] = previous
    probe = predictor.precision_probe
    return {"precision": predictor.precision, "source": predictor.precision_source,
            "load_and_probe_s": seconds, "probe": None if probe is None else probe.to_dict()}


def bare_network(predictor, depth, camera, kwargs):
    """A call of the predictor's generator alone on the grid and condition `predict` builds."""
    grid, _ = predictor.depth_to_grid(*predictor.read_depth(depth, camera), kwargs["roi"])
    force = predictor.force_n(kwargs["force_n"], None)
    raw = predictor.raw_conditions(predictor.condition(kwargs["material"], force,
                                                      kwargs["load_position_m"]))
    module = PrimaryOutput(predictor.loaded.generator).eval()
    occupancy = torch.from_numpy(grid[None, None].astype(np.float32))
    encoded = torch.from_numpy(predictor.loaded.encoder.encode(raw))

    def call():
        with torch.inference_mode():
            return module(occupancy, encoded)

    return call


def accuracy_on_dataset(checkpoint: Path, dataset_path: Path, threads: int,
                        split: str = "test", limit: int = 64) -> list[dict]:
    """Mean |max-deflection error| vs the FEM truth (voxels) for each numeric variant of a
    trained checkpoint, on a dataset split: the accuracy side of each latency change."""
    from defonet.data.dataset import open_dataset
    from defonet.geometry.readout import max_deflection
    from defonet.models.checkpoint import load_generator

    loaded = load_generator(checkpoint)
    dataset = open_dataset(dataset_path, expect_grid=loaded.grid)
    indices = dataset.indices(split)[:limit] or dataset.indices()[:limit]
    arrays = [dataset.arrays(i) for i in indices]
    grids = torch.from_numpy(np.stack([a["input"] for a in arrays]).astype(np.float32))
    grids = grids.unsqueeze(1)  # (B, 1, R, R, R)
    raw = dataset.condition_matrix(indices)
    encoded = torch.from_numpy(loaded.encoder.encode(raw))
    module = PrimaryOutput(loaded.generator).eval()
    kind = loaded.readout_kind
    reference_key = "undeformed_tsdf" if kind == "tsdf" else "undeformed_fraction"
    truth_m = np.array([dataset.samples_meta[i]["meta"].get("max_deflection_m", np.nan)
                        for i in indices], dtype=float)

    def to_primary(out: torch.Tensor) -> np.ndarray:
        out = out.float()
        return (out if loaded.output_kind == "tsdf" else torch.sigmoid(out)).numpy()

    def torch_variant(autocast=False, channels_last=False):
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16,
                                                    enabled=autocast):
            x = grids.contiguous(memory_format=torch.channels_last_3d) if channels_last else grids
            return to_primary(module(x, encoded))

    def one_by_one(run) -> np.ndarray:  # batch 1, as a robot calls it
        return to_primary(torch.cat([run(grids[i:i + 1], encoded[i:i + 1])
                                     for i in range(len(indices))]))

    def onnx_variant():
        session, _, _ = onnx_session(module, (grids[:1], encoded[:1]), threads)
        return one_by_one(session_runner(session))

    def int8_variant():  # calibrated on training inputs, never on the split it is scored on
        train = dataset.indices("train")[:16]
        calibration_grids = torch.from_numpy(np.stack(
            [dataset.arrays(i)["input"] for i in train]).astype(np.float32)).unsqueeze(1)
        calibration_codes = torch.from_numpy(loaded.encoder.encode(dataset.condition_matrix(train)))
        session, _ = onnx_int8_session(
            module, (grids[:1], encoded[:1]),
            [(calibration_grids[i:i + 1], calibration_codes[i:i + 1]) for i in range(len(train))],
            threads)
        return one_by_one(session_runner(session))

    def openvino_variant():
        request = openvino_request(module, (grids[:1], encoded[:1]), threads, "LATENCY")
        outs = [next(iter(request.infer([grids[i:i + 1].numpy(),
                                         encoded[i:i + 1].numpy()]).values())).copy()
                for i in range(len(indices))]
        return to_primary(torch.from_numpy(np.concatenate(outs)))

    rows = []
    variants = {"fp32": torch_variant, "bf16 autocast": lambda: torch_variant(autocast=True),
                "channels-last": lambda: torch_variant(channels_last=True),
                "ONNX Runtime": onnx_variant, STATIC_INT8: int8_variant}
    if openvino_installed():
        variants["OpenVINO"] = openvino_variant
    for name, fn in variants.items():
        predicted = fn()
        errors = []
        for k, a in enumerate(arrays):
            d = max_deflection(a[reference_key], predicted[k], dataset.grid, kind)
            errors.append(abs(d.max_m - truth_m[k]) / dataset.grid.pitch_m)
        rows.append({"variant": name, "samples": len(indices), "split": split,
                     "mean_error_vox": float(np.nanmean(errors)),
                     "max_error_vox": float(np.nanmax(errors))})
    return rows


def fmt(ms: float) -> str:
    return f"{ms:.1f}" if ms < 1000 else f"{ms / 1000:.2f} s"


def predictor_lines(pred: dict) -> list[str]:
    """The end-to-end section: both precisions timed, and what `--precision auto` picked."""
    lines = ["## End-to-end `Predictor.predict` (640×480 depth image → verdict)", "",
             f"Checkpoint: {pred['checkpoint']}. Best of {pred['reps']} calls per stage, each "
             "precision timed in its own block (ms):", "",
             "| precision | conditions | depth → grid | network | readout | total | "
             "bare network, same rounds |",
             "|---|---|---|---|---|---|---|"]
    for precision in ("fp32", "bf16"):
        t = pred[precision]
        bare = f"{t['bare_network']:.1f}" if "bare_network" in t else "—"
        lines.append(f"| {precision} | {t['conditions']:.1f} | {t['depth_to_grid']:.1f} | "
                     f"{t['network']:.1f} | {t['readout']:.1f} | {t['total']:.1f} | {bare} |")
    lines.append("")
    auto = pred.get("auto")
    if auto:
        faster = min(("fp32", "bf16"), key=lambda p: pred[p]["total"])
        probe = auto["probe"]
        how = (f"probe: best network call fp32 {probe['best_ms']['fp32']:.1f} ms, bf16 "
               f"{probe['best_ms']['bf16']:.1f} ms over {probe['calls']['fp32']} + "
               f"{probe['calls']['bf16']} timed calls" if probe else auto["source"])
        kept = ("once per machine and network" if auto["source"] == "measured"
                else auto["source"])
        lines += [f"`--precision auto` picks **{auto['precision']}** here ({how}; load and "
                  f"probe {auto['load_and_probe_s']:.2f} s, {kept}); "
                  f"the faster end to end in the table: {faster} → "
                  f"{'agrees' if faster == auto['precision'] else 'DISAGREES'}.", ""]
    return lines


def report(results: dict) -> str:
    fem = results["fem"]
    fem_ms = next(iter(fem.values()))["cold_ms"]
    base = results["compact"][0]["batch1"]["min_ms"]
    lines = [
        "# Prediction latency vs FEM",
        "",
        f"Generated by `benchmarks/bench_predict.py` on {results['machine']}, "
        f"torch {results['torch']}, {results['threads']} threads, 64³ grid. "
        f"{results['when']}, load average {results['load']} at the start"
        f"{' (other jobs were running)' if float(results['load']) >= 1.0 else ''}: the *best* "
        "of N runs is the uncontended latency, the median shows any contention. This benchmark "
        "is CPU-only; the paper-size model is a GPU model (its CPU row is for scale).",
        "",
        "## Generators (batch 1 latency, batch 16 throughput)",
        "",
        "| model / variant | params | batch 1 best (ms) | batch 1 median (ms) | "
        "batch 16 best (samples/s) | cold bridge FEM / prediction | max abs ΔTSDF vs fp32 (vox) | "
        "occupancy flips |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in results["compact"] + results["paper"]:
        b1 = row["batch1"]["min_ms"]
        b1_median = row["batch1"]["median_ms"]
        b16 = 16e3 / row["batch16"]["min_ms"] if "batch16" in row else float("nan")
        delta = row.get("max_abs_tsdf_vox")
        flips = row.get("occupancy_flips")
        lines.append(
            f"| {row['variant']} | {row.get('params', '')} | {fmt(b1)} | {fmt(b1_median)} | "
            f"{'—' if b16 != b16 else f'{b16:.1f}'} | "
            f"{fem_ms / b1:.1f}× | {'—' if delta is None else f'{delta:.2g}'} | "
            f"{'—' if flips is None else f'{100 * flips:.3f} %'} |"
        )
    # The ratios and the goal are the default model's (slim, what `make repro` trains) in its
    # fastest numerically-equal form; a row of another architecture is a different model.
    best = min((r for r in results["compact"] if r["family"] == "slim"),
               key=lambda r: r["batch1"]["min_ms"])
    overall = min(results["compact"], key=lambda r: r["batch1"]["min_ms"])
    other = ("" if overall is best else
             f"; fastest row: {overall['variant']} {fmt(overall['batch1']['min_ms'])} ms"
             + (" (another architecture, a model of its own)" if overall["family"] is None
                else ""))
    lines += ["", f"Baseline compact fp32 batch 1: {fmt(base)} ms; the default model (slim) at "
              f"its fastest: {best['variant']} {fmt(best['batch1']['min_ms'])} ms{other}. "
              "Goal: ≤ 10 ms.", ""]
    lines += ["## FEM (physics.fem.solve) for the same scenes", "",
              "| scene | unknowns | cold solve (ms) | warm solve, cached factorisation (ms) | "
              "max deflection (mm) |", "|---|---|---|---|---|"]
    for name, row in fem.items():
        reused = not math.isnan(row["warm_ms"])  # no warm figure where nothing is reused
        warm = fmt(row["warm_ms"]) if reused else "— (none: a load path per solve)"
        lines.append(f"| {name} | {row['n_unknowns']} | {fmt(row['cold_ms'])} | {warm} | "
                     f"{row['max_deflection_mm']:.2f} |")
    fastest_ms = best["batch1"]["min_ms"]
    ratios = ", ".join(
        f"{name}: cold {row['cold_ms'] / fastest_ms:.1f}×"
        + ("" if math.isnan(row["warm_ms"]) else f", warm {row['warm_ms'] / fastest_ms:.1f}×")
        for name, row in fem.items())
    lines += ["", f"FEM time / the default model's fastest prediction ({best['variant']}, "
              f"{fmt(fastest_ms)} ms), measured in this run: {ratios}. Our FEM is itself fast "
              "(structured quadratic bricks, one cached SuperLU factorisation per plank), so "
              "on planks the network's edge is modest; it grows with the mesh (foam) and "
              "vanishes against COMSOL.", "",
              "The paper's COMSOL took 12 min 45 s per case; its prediction ~1 s on a "
              "Titan X GPU.", ""]
    onnx = [r for r in results["compact"] if ("ONNX" in r["variant"] or "OpenVINO" in r["variant"])
            and STATIC_INT8 not in r["variant"]]
    if onnx:
        lines += ["## Inference engines against PyTorch fp32 (same weights)", ""]
        for row in onnx:
            ok = row["max_abs_tsdf_vox"] <= 1e-4
            lines.append(f"- {row['variant']}: max |Δ| vs PyTorch {row['max_abs_tsdf_vox']:.2g} "
                         f"voxels → {'PASS' if ok else 'FAIL'} (tolerance 1e-4)")
        lines.append("")
    if results.get("predictor"):
        lines += predictor_lines(results["predictor"])
    if results.get("accuracy"):
        acc = results["accuracy"]
        lines += ["## Accuracy of each numeric variant (trained checkpoint)", "",
                  f"Max-deflection error vs the FEM truth on {acc[0]['samples']} "
                  f"`{acc[0]['split']}` samples of `{results['dataset']}`:", "",
                  "| variant | mean error (vox) | worst (vox) |", "|---|---|---|"]
        for row in acc:
            lines.append(f"| {row['variant']} | {row['mean_error_vox']:.3f} | "
                         f"{row['max_error_vox']:.3f} |")
        lines.append("")
    lines += ["## Notes", "",
              "- Batch-1 variants were timed round-robin (one call of each per round, "
              f"{results['compact'][0]['batch1']['reps']} rounds), so all saw the same "
              "contention; the *best* column is the closest to an idle machine.",
              *results["notes"], ""]
    return "\n".join(lines)


def torch_runner(module, autocast: bool = False, channels_last: bool = False):
    if channels_last:
        module = module.to(memory_format=torch.channels_last_3d)

    def run(x, c):
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16,
                                                    enabled=autocast):
            if channels_last:
                x = x.contiguous(memory_format=torch.channels_last_3d)
            return module(x, c)

    return run


def onednn_head(module: PrimaryOutput) -> PrimaryOutput:
    module.generator.subpixel_head = False
    return module


def onnx_runner(module, batch1, threads: int, notes: list[str], name: str):
    session, export_s, size = onnx_session(module, batch1, threads)
    notes.append(f"- ONNX export of {name}: {export_s:.1f} s, {size / 1e6:.1f} MB (opset 17, "
                 "TorchScript exporter; onnxruntime CPUExecutionProvider).")
    return session_runner(session)


def int8_runner(module, batch1, threads: int, notes: list[str]):
    """Static int8 through ONNX Runtime, calibrated on 8 plank inputs under random conditions
    (the weights are random here too; the accuracy table quantises the trained checkpoint)."""
    generator = torch.Generator().manual_seed(1)
    calibration = [(plank_input(1), torch.rand(batch1[1].shape, generator=generator))
                   for _ in range(8)]
    session, quantise_s = onnx_int8_session(module, batch1, calibration, threads)
    notes.append(f"- {STATIC_INT8}: QDQ, int8 weights per output channel, uint8 activations "
                 f"calibrated on 8 inputs (onnxruntime.quantization, {quantise_s:.1f} s).")
    return session_runner(session)


def session_runner(session):
    """An ONNX Runtime session as a `(occupancy, condition) -> output` tensor function."""
    def run(x, c):
        return torch.from_numpy(session.run(None, {"occupancy": x.numpy(),
                                                   "condition": c.numpy()})[0])

    return run


def openvino_installed() -> bool:
    try:
        import openvino  # noqa: F401
    except ImportError:
        return False
    return True


def openvino_runner(module, batch1, threads: int, hint: str):
    request = openvino_request(module, batch1, threads, hint)

    def run(x, c):
        return torch.from_numpy(next(iter(request.infer([x.numpy(), c.numpy()]).values())))

    return run


def interleaved_variants(batch1, batch16, args, notes: list[str]) -> list[dict]:
    """Time every variant round-robin, so each one sees the same share of a busy machine."""
    compact_spec, slim_spec = model_spec("compact"), model_spec("slim")

    def fresh(spec):
        return PrimaryOutput(build(spec)).eval()

    variants = [  # (name, runner, reference family, params, time batch 16)
        ("compact fp32 (baseline)", torch_runner(fresh(compact_spec)), "compact", True),
        ("compact + channels-last", torch_runner(fresh(compact_spec), channels_last=True),
         "compact", True),
        ("compact + bf16 autocast", torch_runner(fresh(compact_spec), autocast=True),
         "compact", True),
        ("compact + bf16 + channels-last",
         torch_runner(fresh(compact_spec), autocast=True, channels_last=True), "compact", True),
        ("compact + int8 dynamic (Linear only)", torch_runner(
            torch.ao.quantization.quantize_dynamic(fresh(compact_spec), {torch.nn.Linear},
                                                   dtype=torch.qint8)), "compact", True),
        ("compact ONNX Runtime", onnx_runner(fresh(compact_spec), batch1, args.threads, notes,
                                             "compact"), "compact", True),
        ("compact, max-pool downsampling (paper style)",
         torch_runner(fresh(dict(compact_spec, downsampling="maxpool"))), None, False),
        ("slim 8/16/32/64 channels fp32", torch_runner(fresh(slim_spec)), "slim", True),
        # the same network before models.subpixel: oneDNN's transposed conv at the 64³ level
        ("slim, oneDNN 64³ level (before the sub-pixel head)",
         torch_runner(onednn_head(fresh(slim_spec))), "slim", True),
        ("slim + bf16 + channels-last",
         torch_runner(fresh(slim_spec), autocast=True, channels_last=True), "slim", True),
        ("slim ONNX Runtime", onnx_runner(fresh(slim_spec), batch1, args.threads, notes, "slim"),
         "slim", True),
        (f"slim {STATIC_INT8}", int8_runner(fresh(slim_spec), batch1, args.threads, notes),
         "slim", True),
        # a model-side lever: a 2×2×2 head kernel does 8× fewer FLOPs at the 64³ level (a
        # retrained model: model.generator.head_kernel=2; trained, it was less accurate than 4³)
        ("slim, head kernel 2 (fewer FLOPs at 64³)",
         torch_runner(fresh(dict(slim_spec, head_kernel=2))), None, True),
        # and half the widths at 64³ and 32³ (sweep=width_ablation: its accuracy over 5
        # seeds is in reports/ablation_width.md)
        ("slim, first levels 4/8 channels (narrower at 64³/32³)",
         torch_runner(fresh(dict(slim_spec, channels=[4, 8, 32, 64]))), None, True),
    ]
    if openvino_installed():
        import openvino

        variants += [
            (f"slim OpenVINO {hint.lower()} hint", openvino_runner(fresh(slim_spec), batch1,
                                                                   args.threads, hint),
             "slim", False)
            for hint in ("LATENCY", "THROUGHPUT")]
        notes.append(f"- OpenVINO {openvino.__version__} CPU plugin, fp32 "
                     "(INFERENCE_PRECISION_HINT f32), one stream, read from the ONNX export; "
                     "batch 16 not timed (the request is compiled for batch 1).")
    else:
        notes.append('- OpenVINO not installed here (`pip install ".[engines]"`; `make bench` '
                     "installs it): its rows are missing.")
    if not args.no_compile:
        try:
            t = time.perf_counter()
            compiled = torch.compile(fresh(compact_spec), dynamic=False)
            runner = torch_runner(compiled)
            runner(*batch1)
            notes.append(f"- torch.compile (inductor) took {time.perf_counter() - t:.0f} s to "
                         "compile batch 1 before the timings (batch 16 not timed: it would "
                         "compile again).")
            variants.append(("compact + torch.compile (inductor)", runner, "compact", False))
        except Exception as exc:  # inductor needs a C++ compiler; report, do not fail
            notes.append(f"- torch.compile unavailable here: {' '.join(str(exc).split())[:200]}")
    references = {"compact": fresh(compact_spec), "slim": fresh(slim_spec)}
    with torch.inference_mode():
        references = {k: m(*batch1) for k, m in references.items()}
    params = {"compact": count_parameters(build(compact_spec)),
              "slim": count_parameters(build(slim_spec))}
    rows = []
    for name, runner, family, _ in variants:
        for _ in range(3):  # warm-up: oneDNN primitive creation, ORT arena
            output = runner(*batch1)
        row = {"variant": name, "family": family, "times1": [], "times16": []}
        if family and not name.endswith(("(baseline)", "channels fp32")):
            row.update(compare(references[family], output))
        if name.endswith(("(baseline)", "channels fp32")):
            row["params"] = f"{params[family] / 1e6:.2f} M"
        rows.append(row)
    started = time.perf_counter()
    for _ in range(args.reps):
        for row, (_, runner, _, _) in zip(rows, variants):
            t = time.perf_counter()
            runner(*batch1)
            row["times1"].append(1e3 * (time.perf_counter() - t))
        if time.perf_counter() - started > args.budget_s:
            break
    for _ in range(2):
        for row, (_, runner, _, with16) in zip(rows, variants):
            if with16:
                t = time.perf_counter()
                runner(*batch16)
                row["times16"].append(1e3 * (time.perf_counter() - t))
    for row in rows:
        times1, times16 = row.pop("times1"), row.pop("times16")
        row["batch1"] = {"median_ms": statistics.median(times1), "min_ms": min(times1),
                         "reps": len(times1)}
        if times16:
            row["batch16"] = {"median_ms": statistics.median(times16), "min_ms": min(times16),
                              "reps": len(times16)}
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--reps", type=int, default=30)
    parser.add_argument("--paper-reps", type=int, default=2)
    parser.add_argument("--budget-s", type=float, default=90.0,
                        help="time budget of the interleaved batch-1 rounds")
    parser.add_argument("--no-compile", action="store_true", help="skip torch.compile")
    parser.add_argument("--checkpoint", type=Path,
                        help="time Predictor.predict with it (default: a random-weight one of "
                             "--model)")
    parser.add_argument("--model", default="slim",
                        help="conf/model/<name> of the random-weight checkpoint Predictor.predict "
                             "is timed with when no --checkpoint is given (default: slim, the "
                             "CPU profile's model)")
    parser.add_argument("--dataset", type=Path,
                        help="with --checkpoint: measure each numeric variant's accuracy on it")
    parser.add_argument("--predictor-only", action="store_true",
                        help="time only Predictor.predict (fp32, bf16 and what auto picks) and "
                             "print that section; writes no report")
    parser.add_argument("--out", type=Path, default=ROOT / "reports" / "benchmark.md")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.predictor_only:
        with tempfile.TemporaryDirectory() as folder:
            checkpoint = args.checkpoint or random_checkpoint(Path(folder), args.model)
            pred = bench_predictor(checkpoint, args.reps)
        pred["checkpoint"] = (str(args.checkpoint) if args.checkpoint
                              else f"{args.model}, random weights")
        print(f"{hardware.describe_cpu()}, torch {torch.__version__}, {args.threads} threads, "
              f"load average {os.getloadavg()[0]:.1f}\n")
        print("\n".join(predictor_lines(pred)))
        return 0
    load_at_start = f"{os.getloadavg()[0]:.1f}"
    started = time.perf_counter()
    notes = []
    batch1 = (plank_input(1), conditions(1))
    batch16 = (plank_input(16), conditions(16))

    rows = interleaved_variants(batch1, batch16, args, notes)
    paper = build(model_spec("paper"))
    paper_row = bench_torch("paper fp32 (GPU model)", PrimaryOutput(paper), batch1,
                            batch16, args.paper_reps, warmup=1, reps16=1)
    paper_row["params"] = f"{count_parameters(paper) / 1e6:.0f} M"
    del paper

    results = {
        "machine": hardware.describe_cpu(),
        "torch": torch.__version__, "threads": args.threads, "load": load_at_start,
        "when": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "compact": rows, "paper": [paper_row], "fem": bench_fem(3), "notes": notes,
    }
    if args.checkpoint is not None and args.dataset is not None:
        results["dataset"] = str(args.dataset)
        results["accuracy"] = accuracy_on_dataset(args.checkpoint, args.dataset, args.threads)
    with tempfile.TemporaryDirectory() as folder:
        checkpoint = args.checkpoint or random_checkpoint(Path(folder), args.model)
        label = str(args.checkpoint) if args.checkpoint else f"{args.model}, random weights"
        results["predictor"] = bench_predictor(checkpoint, args.reps)
        results["predictor"]["checkpoint"] = label
    notes += [
        "- Weights are random (seeded) unless a checkpoint is given: latency does not depend on "
        "the weights, and the ΔTSDF / flip columns measure what each *numeric* change does to "
        "the same network's output.",
        "- Architecture changes (slim channels, max-pool) change the model; their accuracy "
        "needs a training of their own (`model=slim`), not measured by this script: "
        "`benchmarks/check_predict_unseen.py` and `src/evaluate.py` score a trained one.",
        "- int8 dynamic quantisation only covers Linear layers (PyTorch has no dynamic int8 "
        "Conv3d); the convs dominate the FLOPs, so expect little gain.",
        f"- Whole benchmark: {time.perf_counter() - started:.0f} s.",
    ]
    text = report(results)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    handle, tmp = tempfile.mkstemp(prefix=".benchmark-", dir=args.out.parent)
    with os.fdopen(handle, "w") as stream:
        stream.write(text)
    os.replace(tmp, args.out)
    json_path = args.out.with_suffix(".json")
    handle, tmp = tempfile.mkstemp(prefix=".benchmark-", dir=args.out.parent)
    with os.fdopen(handle, "w") as stream:
        json.dump(results, stream, indent=1, default=str)
    os.replace(tmp, json_path)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
