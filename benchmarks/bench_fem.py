"""FEM + dataset-sample benchmark: seconds per sample, unknowns, accuracy vs closed form.

    python benchmarks/bench_fem.py [--reps 5] [--json out.json]

Per scene it times, on ONE core (BLAS limited to one thread, one process): the FEM solve (for
planks both the first solve, which assembles and factorises, and a repeat, which reuses the
factorisation as a dataset's later samples of the same plank do), the
voxelisation of the deformed body and the synthetic depth view, i.e. one dataset sample end to
end (the undeformed body's grids are memoised per dataset, so they are not counted). Both wall
and CPU seconds are reported: on a shared machine CPU seconds are the fairer figure. Accuracy:
bridges against Euler–Bernoulli (full-width strip load), the landed linear foam patch model
against Steinbrenner's layered Boussinesq estimate. The foam dataset's rigid-wheel hyperfoam
contact is timed per converged load step of one load path (payloads 0–5 kg, six steps), which
is what a foam dataset pays per sample besides voxelising; and the whole foam `simulate` stage
is run as the pipeline runs it (params.yaml's sample count and n_jobs).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from defonet.config import compose  # noqa: E402
from defonet.data import simulate as sim  # noqa: E402
from defonet.geometry import kernels  # noqa: E402
from defonet.geometry.voxelize import voxelize_mesh  # noqa: E402
from defonet.physics import beam  # noqa: E402
from defonet.physics.fem import solve, solve_wheel_path  # noqa: E402
from defonet.physics.indentation import layered_centre_sink_m  # noqa: E402
from defonet.physics.loads import robot_weight_n, wheel_force_n  # noqa: E402
from defonet.physics.scenes import (  # noqa: E402
    BridgeScene,
    PressurePatchFoamScene,
    WheelOnFoamScene,
)


def timed(fn, reps: int):
    walls, cpus, result = [], [], None
    for _ in range(reps):
        w0, c0 = time.perf_counter(), time.process_time()
        result = fn()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return result, statistics.median(walls), statistics.median(cpus)


def bench_dataset_sample(dataset: str, scene, reps: int) -> dict:
    cfg = sim._plain(compose("simulate", [f"dataset={dataset}"]))["dataset"]
    grid, view = sim.grid_from_config(cfg), sim.view_from_config(cfg)
    from defonet.physics import fem

    def cold_solve():
        fem._plank_factorisation.cache_clear()  # include assembly + LU factorisation
        return solve(scene)

    _, cold_wall, cold_cpu = timed(cold_solve, max(1, reps // 2))
    solution, fem_wall, fem_cpu = timed(lambda: solve(scene), reps)
    _, vox_wall, vox_cpu = timed(lambda: voxelize_mesh(solution.deformed_mesh, grid, 3.0), reps)
    _, ref_wall, _ = timed(lambda: voxelize_mesh(solution.deformed_mesh, grid, 3.0,
                                                 engine="reference"), max(1, reps // 2))
    _, view_wall, view_cpu = timed(
        lambda: sim.synthetic_view_occupancy(scene, grid, view, noise_seed=0), reps)
    return {"dataset": dataset, "unknowns": solution.n_unknowns, "fem_cold_s": cold_wall,
            "fem_cold_cpu_s": cold_cpu,
            "fem_s": fem_wall, "fem_cpu_s": fem_cpu, "voxelise_s": vox_wall,
            "voxelise_cpu_s": vox_cpu, "voxelise_reference_s": ref_wall, "view_s": view_wall, "view_cpu_s": view_cpu,
            "sample_s": fem_wall + vox_wall + view_wall,
            "sample_cpu_s": fem_cpu + vox_cpu + view_cpu,
            "max_deflection_m": solution.max_deflection_m,
            "max_deflection_voxels": solution.max_deflection_m / grid.pitch_m}


def beam_accuracy() -> list[dict]:
    rows = []
    for length, position, material, thickness in [(0.6, 0.1, "plywood", 0.006),
                                                   (0.6, 0.3, "plywood", 0.006),
                                                   (0.6, 0.3, "aluminium", 0.005),
                                                   (1.3, 0.65, "plywood", 0.008)]:
        scene = BridgeScene(length, 0.3, thickness, material, robot_weight_n(5.0), position,
                            load_patch_m=(0.04, 0.3))
        solution = solve(scene)
        expected, x_expected = beam.max_deflection_m(
            length, scene.force_n, position, scene.material.youngs_modulus_pa,
            scene.second_moment_m4, patch_length_m=0.04)
        rows.append({"case": f"{material} {thickness * 1e3:.0f} mm, L={length} m, a={position} m",
                     "fem_m": solution.max_deflection_m, "beam_m": expected,
                     "error_pct": 100 * (solution.max_deflection_m / expected - 1),
                     "x_fem_m": solution.max_deflection_x_m, "x_beam_m": x_expected})
    return rows


def wheel_path_timing() -> list[dict]:
    """Seconds per converged hyperelastic load step: one path per wheel, 8 cm soft foam."""
    import numpy as np

    rows = []
    for wheel in ("castor", "side"):
        forces = [wheel_force_n(wheel, p) for p in np.linspace(0.0, 5.0, 6)]
        scene = WheelOnFoamScene(0.4, 0.4, 0.08, "pu_foam_soft", wheel, forces[0], 0.2)
        w0, c0 = time.perf_counter(), time.process_time()
        solutions = solve_wheel_path(scene, forces)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        rows.append({"wheel": wheel, "unknowns": solutions[0].n_unknowns, "steps": len(forces),
                     "path_s": wall, "path_cpu_s": cpu, "step_s": wall / len(forces),
                     "newton_per_step": float(np.mean([s.contact["newton_iterations"]
                                                       for s in solutions])),
                     "sinks_cm": [round(100 * s.max_deflection_m, 3) for s in solutions]})
    return rows


def simulate_stage(dataset: str) -> dict:
    """The pipeline's `simulate@<dataset>` stage as `dvc repro` runs it (params.yaml's sample
    count and FEM processes), into a temporary folder: wall seconds for the whole stage."""
    import subprocess
    import tempfile

    import yaml

    root = Path(__file__).resolve().parents[1]
    params = yaml.safe_load((root / "params.yaml").read_text())
    n_samples, n_jobs = params["datasets"][dataset]["n_samples"], params["n_jobs"]
    with tempfile.TemporaryDirectory() as folder:
        started = time.perf_counter()
        subprocess.run([sys.executable, str(root / "src" / "simulate.py"), f"dataset={dataset}",
                        f"out={folder}/{dataset}", f"seed={params['seed']}", f"n_jobs={n_jobs}",
                        f"n_samples={n_samples}", "progress=false"], check=True, cwd=root,
                       stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - started
    return {"dataset": dataset, "n_samples": n_samples, "n_jobs": n_jobs, "stage_s": wall,
            "per_sample_s": wall / n_samples}


def foam_accuracy() -> list[dict]:
    rows = []
    for wheel in ("castor", "side"):
        for payload in (0.0, 5.0):
            force = wheel_force_n(wheel, payload)
            scene = PressurePatchFoamScene(0.4, 0.4, 0.08, "pu_foam_soft", force, 0.2,
                                           wheel=wheel)
            solution = solve(scene)
            estimate = layered_centre_sink_m(force, scene.load_patch_m, 0.08,
                                             scene.material.youngs_modulus_pa,
                                             scene.material.poisson_ratio)
            rows.append({"case": f"{wheel} wheel, payload {payload:g} kg ({force:.1f} N)",
                         "fem_m": solution.max_deflection_m, "estimate_m": estimate,
                         "error_pct": 100 * (solution.max_deflection_m / estimate - 1)})
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        warm = solve(BridgeScene(0.6, 0.3, 0.006, "plywood", 100.0, 0.3))  # caches / imports
        voxelize_mesh(warm.deformed_mesh, sim.grid_from_config(
            sim._plain(compose("simulate", ["dataset=bridge"]))["dataset"]), 3.0)  # numba JIT
        samples = [
            bench_dataset_sample("bridge", BridgeScene(0.6, 0.3, 0.006, "plywood",
                                                       robot_weight_n(5.0), 0.3), args.reps),
            bench_dataset_sample("generalisation", BridgeScene(1.3, 0.3, 0.008, "plywood",
                                                               robot_weight_n(5.0), 0.65),
                                 args.reps),
            bench_dataset_sample("foam", WheelOnFoamScene(0.4, 0.4, 0.08, "pu_foam_soft",
                                                          "castor", wheel_force_n("castor", 5.0),
                                                          0.2), max(1, args.reps // 2)),
            bench_dataset_sample("foam", WheelOnFoamScene(0.4, 0.4, 0.08, "pu_foam_soft",
                                                          "side", wheel_force_n("side", 5.0),
                                                          0.2), max(1, args.reps // 2)),
        ]
        beams, foams, paths = beam_accuracy(), foam_accuracy(), wheel_path_timing()
    stage = simulate_stage("foam")  # its own processes, n_jobs of them
    from defonet import hardware

    print(f"CPU: {hardware.describe_cpu()}\n")
    print(f"Voxeliser: {'compiled (numba)' if kernels.AVAILABLE else 'numpy reference'}; the "
          "reference column is the numpy voxeliser the compiled one is tested against.\n")
    print("| dataset | unknowns | FEM first s (cpu) | FEM s (cpu) | voxelise s (cpu) | voxelise "
          "reference s | view s (cpu) | sample s (cpu) |")
    print("|---|---|---|---|---|---|---|---|")
    for r in samples:
        print(f"| {r['dataset']} | {r['unknowns']} | {r['fem_cold_s']:.3f} ({r['fem_cold_cpu_s']:.3f})"
              f" | {r['fem_s']:.3f} ({r['fem_cpu_s']:.3f}) | "
              f"{r['voxelise_s']:.3f} ({r['voxelise_cpu_s']:.3f}) | "
              f"{r['voxelise_reference_s']:.3f} | {r['view_s']:.3f} "
              f"({r['view_cpu_s']:.3f}) | {r['sample_s']:.3f} ({r['sample_cpu_s']:.3f}) |")
    print("\n| bridge case (robot + 5 kg, full-width strip) | FEM mm | beam mm | error % |")
    print("|---|---|---|---|")
    for r in beams:
        print(f"| {r['case']} | {r['fem_m'] * 1e3:.3f} | {r['beam_m'] * 1e3:.3f} | "
              f"{r['error_pct']:+.2f} |")
    print("\n| hyperfoam load path (soft PU, 8 cm, payload 0..5 kg) | unknowns | steps | path s "
          "(cpu) | s per load step | Newton its per step | sinks cm |")
    print("|---|---|---|---|---|---|---|")
    for r in paths:
        print(f"| {r['wheel']} wheel | {r['unknowns']} | {r['steps']} | {r['path_s']:.2f} "
              f"({r['path_cpu_s']:.2f}) | {r['step_s']:.2f} | {r['newton_per_step']:.1f} | "
              f"{', '.join(f'{v:.2f}' for v in r['sinks_cm'])} |")
    print(f"\nfoam simulate stage (params.yaml: {stage['n_samples']} samples, n_jobs="
          f"{stage['n_jobs']}): {stage['stage_s']:.1f} s, {stage['per_sample_s']:.2f} s per "
          "sample, start-up included")
    print("\n| linear patch model (landed; soft PU, 8 cm) | FEM mm | layered Boussinesq mm | error % |")
    print("|---|---|---|---|")
    for r in foams:
        print(f"| {r['case']} | {r['fem_m'] * 1e3:.2f} | {r['estimate_m'] * 1e3:.2f} | "
              f"{r['error_pct']:+.2f} |")
    if args.json:
        args.json.write_text(json.dumps({"samples": samples, "beam": beams, "foam": foams,
                                         "wheel_paths": paths, "foam_stage": stage},
                                        indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
