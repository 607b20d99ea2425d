"""`defonet predict` on depth PNGs of unseen bridge scenes, verdicts against the FEM (issue 7).

For each case (material × payload × load position) it renders a fresh depth PNG of the
dataset's plank with the dataset's camera placement and sensor noise model (a new noise seed
per case; `--clean` renders without noise), writes the camera YAML, runs the
`defonet predict` CLI as a robot stack would (a subprocess, JSON out), solves the same scene with
the FEM, and compares max deflection and verdict. With a calibrated checkpoint it also reports
whether the FEM value lies in the predicted interval, and the three-way verdict: the check
fails if any case the FEM calls unsafe is called safe. The load positions default to ones the
Table-I cases do not use (random training loads are continuous, so no scene is seen twice).

    python benchmarks/check_predict_unseen.py --checkpoint models/bridge/generator.pt \
        [--dataset-config conf/dataset/bridge.yaml] [--clean] [--out reports/predict_check.md]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from defonet.data.simulate import camera_for_scene, view_from_config
from defonet.geometry.depth import KinectNoise, render_depth, save_depth_png
from defonet.physics import fem
from defonet.physics.loads import robot_weight_n
from defonet.physics.scenes import BridgeScene
from defonet.planning.safety import TURTLEBOT2_CLEARANCE_M

ROOT = Path(__file__).resolve().parents[1]


def scene_for(dataset_cfg: dict, material: str, payload_kg: float, position_m: float) -> BridgeScene:
    body = dataset_cfg["body"]
    thickness = body["thickness_m"]
    thickness_m = float(thickness[material] if isinstance(thickness, dict) else thickness)
    return BridgeScene(float(body["length_m"]), float(body["width_m"]), thickness_m, material,
                       robot_weight_n(payload_kg), position_m,
                       load_patch_m=tuple(dataset_cfg["load"]["patch_m"]))


def roi_for(scene: BridgeScene) -> list[float]:
    """A world box around the plank: 2 cm beyond its ends and sides, 5 cm below its top."""
    lower, upper = scene.bounds_m()
    return [lower[0] - 0.02, lower[1] - 0.02, upper[2] - 0.05,
            upper[0] + 0.02, upper[1] + 0.02, upper[2] + 0.01]


def predict_cli(checkpoint: Path, scene: BridgeScene, view, payload_kg: float, folder: Path,
                noise: KinectNoise | None, precision: str = "fp32") -> dict:
    camera = camera_for_scene(scene, view)
    depth_m = render_depth(scene.undeformed_mesh(), camera)
    png = save_depth_png(folder / "depth.png", noise.apply(depth_m) if noise else depth_m)
    camera_yaml = folder / "camera.yaml"
    camera_yaml.write_text(yaml.safe_dump(camera.to_dict()))
    out_json = folder / "prediction.json"
    argv = [str(Path(sys.executable).with_name("defonet")), "predict",
            "--checkpoint", str(checkpoint), "--depth", str(png), "--camera", str(camera_yaml),
            "--material", scene.material.name, "--payload-kg", str(payload_kg),
            "--load-position-m", str(scene.load_position_m),
            "--roi", *[str(v) for v in roi_for(scene)], "--json", str(out_json),
            "--precision", precision]
    done = subprocess.run(argv, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"defonet predict failed: {done.stderr.strip().splitlines()[-1]}")
    return json.loads(out_json.read_text())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, default=ROOT / "models/bridge/generator.pt")
    parser.add_argument("--dataset-config", type=Path, default=ROOT / "conf/dataset/bridge.yaml")
    parser.add_argument("--positions-m", type=float, nargs="+", default=[0.15, 0.25, 0.3])
    parser.add_argument("--payloads-kg", type=float, nargs="+", default=[0.0, 5.0])
    parser.add_argument("--clean", action="store_true", help="render depth without sensor noise")
    parser.add_argument("--noise-seed", type=int, default=1000,
                        help="first noise seed (one new seed per case)")
    parser.add_argument("--precision", choices=("fp32", "bf16"), default="fp32")
    parser.add_argument("--out", type=Path, default=ROOT / "reports/predict_check.md")
    args = parser.parse_args()
    if not args.checkpoint.is_file():
        print(f"error: no checkpoint at {args.checkpoint} (run `make repro` first)", file=sys.stderr)
        return 2
    dataset_cfg = yaml.safe_load(args.dataset_config.read_text())
    view = view_from_config(dataset_cfg)
    clearance = TURTLEBOT2_CLEARANCE_M
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for material in dataset_cfg["materials"]:
            for payload in args.payloads_kg:
                for position in args.positions_m:
                    scene = scene_for(dataset_cfg, material, payload, position)
                    noise = None if args.clean or view.noise is None else KinectNoise(
                        seed=args.noise_seed + len(rows), **view.noise)
                    began = time.perf_counter()
                    predicted = predict_cli(args.checkpoint, scene, view, payload, Path(tmp), noise,
                                            args.precision)
                    cli_s = time.perf_counter() - began
                    truth_m = fem.solve(scene).max_deflection_m
                    rows.append({
                        "material": material, "payload_kg": payload, "load_position_m": position,
                        "fem_m": truth_m, "fem_safe": truth_m < clearance,
                        "predicted_m": predicted["max_deflection_m"],
                        "predicted_safe": predicted["verdict"]["safe"],
                        "status": predicted["verdict"]["status"],
                        "interval_m": predicted["verdict"].get("interval_m"), "cli_s": cli_s,
                    })
                    print(f"{material} {payload:g} kg @ {position:g} m: FEM {truth_m * 100:.2f} cm, "
                          f"predicted {predicted['max_deflection_m'] * 100:.2f} cm", flush=True)
    right = sum(r["fem_safe"] == (r["predicted_m"] < clearance) for r in rows)
    calibrated = all(r["interval_m"] is not None for r in rows)
    unsafe_called_safe = sum((not r["fem_safe"]) and r["status"] == "safe" for r in rows)
    inside = sum(r["interval_m"] is not None and r["interval_m"][0] <= r["fem_m"]
                 and (r["interval_m"][1] is None or r["fem_m"] <= r["interval_m"][1])
                 for r in rows)
    lines = [
        "# `defonet predict` on unseen bridge scenes vs the FEM",
        "",
        f"`python benchmarks/check_predict_unseen.py --checkpoint {args.checkpoint.relative_to(ROOT) if args.checkpoint.is_relative_to(ROOT) else args.checkpoint} --precision {args.precision}`: "
        f"a fresh depth PNG per case ({'noise-free' if args.clean else 'the dataset sensor noise model, new seeds'}), "
        "the CLI's JSON, the FEM of the same scene; "
        f"clearance {clearance * 100:.1f} cm.",
        "",
        "| material | payload (kg) | load at (m) | FEM (cm) | FEM verdict | predicted (cm) | point verdict | interval (cm) | verdict | predicted − clearance (cm) | CLI s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        word = {True: "safe", False: "UNSAFE"}
        point_safe = r["predicted_m"] < clearance
        mark = "" if r["fem_safe"] == point_safe else " ✗"
        status_mark = " ✗" if (not r["fem_safe"]) and r["status"] == "safe" else ""
        lines.append(f"| {r['material']} | {r['payload_kg']:g} | {r['load_position_m']:g} | "
                     f"{r['fem_m'] * 100:.2f} | {word[r['fem_safe']]} | {r['predicted_m'] * 100:.3f} | "
                     f"{word[point_safe]}{mark} | {_interval_cm(r['interval_m'])} | "
                     f"{r['status']}{status_mark} | "
                     f"{(r['predicted_m'] - clearance) * 100:+.3f} | {r['cli_s']:.1f} |")
    closest = min(rows, key=lambda r: abs(r["predicted_m"] - clearance))
    lines += ["", f"Verdicts matching the FEM: **{right}/{len(rows)}**. Closest call: "
              f"{closest['material']} {closest['payload_kg']:g} kg at {closest['load_position_m']:g} m, "
              f"predicted {closest['predicted_m'] * 100:.3f} cm against the "
              f"{clearance * 100:.1f} cm clearance (FEM {closest['fem_m'] * 100:.2f} cm).", ""]
    if calibrated:
        counts = {s: sum(r["status"] == s for r in rows) for s in ("safe", "unsafe", "uncertain")}
        lines += [f"Calibrated intervals: the FEM value inside the interval in **{inside}/"
                  f"{len(rows)}** cases; three-way verdicts {counts['safe']} safe, "
                  f"{counts['unsafe']} unsafe, {counts['uncertain']} uncertain; FEM-unsafe "
                  f"cases called safe: **{unsafe_called_safe}**.", ""]
    else:
        lines += ["The checkpoint holds no calibration: no interval, point verdicts only.", ""]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    print(f"{right}/{len(rows)} point verdicts match the FEM; FEM-unsafe called safe: "
          f"{unsafe_called_safe} -> {args.out}")
    return 0 if right == len(rows) and unsafe_called_safe == 0 else 1


def _interval_cm(interval) -> str:
    if interval is None:
        return "—"
    high = "∞" if interval[1] is None else f"{interval[1] * 100:.2f}"
    return f"{interval[0] * 100:.2f}–{high}"


if __name__ == "__main__":
    sys.exit(main())
