"""The `defonet` command. Subcommands register here; each is a thin wrapper over the package.

- `defonet predict`: depth image + material + load → deformed shape, max deflection, verdict.
- `defonet assess-bridge`: safe/unsafe for each payload (a trained model, or closed-form physics).
- `defonet route`: fastest route on a grid map, unsafe deformable regions blocked.
- `defonet calibrate`: a checkpoint's split-conformal margin from a held-out dataset split.
- `defonet compare-margins`: several seeds' own margins against their ensemble's, on the test
  split (docs/calibration.md).

Every user error is one line on stderr and exit code 2; outputs are computed in full before
anything is written, and every file is written to a temporary name and renamed into place.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from defonet import __version__
from defonet.errors import UserError, run_guarded


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
    return value


def _non_negative(text: str) -> float:
    value = _finite(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0: {text!r}")
    return value


def _add_depth_arguments(cmd: argparse.ArgumentParser, required: bool = True) -> None:
    cmd.add_argument("--checkpoint", type=str, required=required,
                     help="generator checkpoint: a generator.pt, or an MLflow model URI "
                          "(models:/defonet-bridge@best, models:/defonet-bridge/latest, "
                          "runs:/<run id>) in $MLFLOW_TRACKING_URI")
    cmd.add_argument("--depth", type=Path, required=required,
                     help="depth image: 16-bit PNG in mm or .npy in metres")
    cmd.add_argument("--camera", type=Path, required=required,
                     help="camera YAML (intrinsics fx fy cx cy, size, world_from_camera pose)")
    cmd.add_argument("--roi", type=_finite, nargs=6, metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"),
                     help="region of interest in world metres that segments the body")
    cmd.add_argument("--wheel", choices=("castor", "side"),
                     help="condition on one wheel's load (foam models) instead of the full weight")
    cmd.add_argument("--clearance-m", type=_finite, default=None,
                     help="robot ground clearance in m (default: the Turtlebot 2's, paper §IV-A)")
    cmd.add_argument("--precision", choices=("auto", "fp32", "bf16"), default="auto",
                     help="network precision on CPU. auto: fp32 without native bf16 units "
                          "(AMX, AVX512-BF16); with them, both are timed on this machine the "
                          "first time (about a second) and the faster is kept in "
                          "$DEFONET_CACHE_DIR, else $XDG_CACHE_HOME/defonet or "
                          "~/.cache/defonet, per CPU, torch version and network")


PREDICT_DESCRIPTION = """\
Predict the deformed body seen in one depth image under the robot's load: its largest
deflection, an interval around it where the checkpoint is calibrated, and whether the robot
may drive onto it (safe, unsafe or uncertain against its ground clearance)."""

PREDICT_OUTPUTS = """\
what it prints (one screen):
  max deflection  the largest sag of the top surface under the load, in mm and voxels, and
                  where (x, y in m); measured against the surface the depth image saw
  interval        with a calibrated checkpoint (defonet calibrate): the split-conformal
                  interval around it, holding the simulated deflection with the stated
                  confidence (e.g. 90%); "unbounded" if the calibration had too few samples.
                  An uncalibrated checkpoint gives no interval and says so in the verdict.
  verdict         SAFE       the interval (uncalibrated: the deflection) lies below the
                             clearance
                  UNSAFE     the interval lies at or above the clearance, or nothing of the
                             body was seen (deflection unknown)
                  UNCERTAIN  the interval straddles the clearance (calibrated checkpoints
                             only); `defonet route` treats it as an obstacle by default
  timings         milliseconds per stage
  precision       fp32 or bf16, the one the network ran in, and why (see --precision)
exit status: 0 for a prediction whatever its verdict, 2 for a user error (one line on stderr).

--json FILE fields (metres unless named otherwise; null where a value is unknown):
  checkpoint, depth, model      what was run
  precision, precision_source   fp32 or bf16, and why: given, measured, cached, no native
                                bf16, or measured on a busy machine, not cached
  max_deflection_m              the largest sag (positive down); max_deflection_voxels likewise
  x_m, y_m                      where it peaks
  verdict.status                "safe", "unsafe" or "uncertain"
  verdict.safe                  true only for "safe" (a bare bool never drives onto uncertain)
  verdict.deflection_m          the deflection judged
  verdict.clearance_m           the robot's ground clearance it is judged against
  verdict.margin_m              clearance minus deflection (> 0: room to spare)
  verdict.interval_m            [low, high]; high null when unbounded; null when uncalibrated
  verdict.confidence            the interval's coverage (e.g. 0.9); null when uncalibrated
  verdict.reason                the verdict in words
  condition                     the values the network was conditioned on (force_n from the
                                payload)
  output_kind                   "tsdf" (voxel units) or "occupancy" (probability)
  grid                          resolution, origin_m, pitch_m of the network's voxel grid
  n_points                      depth points inside the region of interest
  input_voxels                  voxels those points occupy (the network's input)
  predicted_voxels              voxels of the predicted deformed body
  timings_ms                    conditions, depth_to_grid, network, readout, total"""


def _add_plank_arguments(cmd: argparse.ArgumentParser) -> None:
    cmd.add_argument("--material",
                     help="material name: as trained (bridge, foam), or for a planks model a "
                          "material of the table (its E and typical thickness)")
    cmd.add_argument("--youngs-modulus-pa", type=_finite,
                     help="plank Young's modulus in Pa, instead of --material (planks models)")
    cmd.add_argument("--thickness-m", type=_finite,
                     help="plank thickness in m (planks models; overrides the material's "
                          "typical thickness)")


def _plank_extra(args) -> dict:
    """The planks model's inputs the user gave (none: the checkpoint asks for what it needs)."""
    extra = {}
    if args.youngs_modulus_pa is not None:
        extra["youngs_modulus_pa"] = args.youngs_modulus_pa
    if args.thickness_m is not None:
        extra["thickness_m"] = args.thickness_m
    return extra


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="defonet",
        description="Predict how a body deforms under a robot's load (Defo-Net).",
    )
    parser.add_argument("--version", action="version", version=f"defonet {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    cmd = sub.add_parser("predict", help="predict the deformed body seen in one depth image",
                         description=PREDICT_DESCRIPTION, epilog=PREDICT_OUTPUTS,
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_depth_arguments(cmd)
    _add_plank_arguments(cmd)
    load = cmd.add_mutually_exclusive_group(required=True)
    load.add_argument("--payload-kg", type=_non_negative, help="robot payload (kg)")
    load.add_argument("--force-n", type=_non_negative, help="load (N), instead of a payload")
    cmd.add_argument("--load-position-m", type=_finite, help="load position along the span (m)")
    cmd.add_argument("--board-thickness-m", type=_finite,
                     help="foam board thickness (m), for foam models (the grid is centred on "
                          "the wheel's contact point; the camera pose is in that frame)")
    cmd.add_argument("--json", type=Path, help="write the result summary as JSON")
    cmd.add_argument("--mesh", type=Path, help="write the predicted surface (.ply, .glb, ...)")
    cmd.set_defaults(handler=cmd_predict)

    cmd = sub.add_parser("assess-bridge", help="safe/unsafe for each payload of the robot")
    _add_depth_arguments(cmd, required=False)
    cmd.add_argument("--material", help="bridge material (as trained; a planks model or physics "
                                        "mode: a material of the table)")
    cmd.add_argument("--youngs-modulus-pa", type=_finite,
                     help="plank Young's modulus in Pa, instead of --material (planks models)")
    cmd.add_argument("--payload-kg", type=_non_negative, nargs="+", default=[0.0, 5.0])
    cmd.add_argument("--load-position-m", type=_finite, nargs="+", default=None,
                     help="load positions along the span (default: 0.1 0.2 0.3 with a model, "
                          "mid-span with physics)")
    cmd.add_argument("--length-m", type=_finite, help="span (physics mode, no checkpoint)")
    cmd.add_argument("--width-m", type=_finite, help="board width (physics mode)")
    cmd.add_argument("--thickness-m", type=_finite,
                     help="board thickness (physics mode; a planks model: overrides the "
                          "material's typical thickness)")
    cmd.add_argument("--json", type=Path, help="write the table as JSON")
    cmd.set_defaults(handler=cmd_assess_bridge)

    cmd = sub.add_parser("route", help="fastest route on a grid map with deformable regions")
    cmd.add_argument("--map", type=Path, required=True, help="map YAML (conf/maps/*.yaml)")
    cmd.add_argument("--payload-kg", type=_non_negative, default=0.0)
    cmd.add_argument("--clearance-m", type=_finite, default=None)
    cmd.add_argument("--physics", choices=("closed-form", "fem"), default="closed-form",
                     help="sink/sag of regions without a model view (default: closed forms)")
    cmd.add_argument("--checkpoint", action="append", default=[], metavar="KIND=PATH",
                     help="a model for regions of KIND (bridge, foam) that carry a depth `view` "
                          "in the map; repeatable")
    cmd.add_argument("--precision", choices=("auto", "fp32", "bf16"), default="auto")
    cmd.add_argument("--uncertain", choices=("obstacle", "point-estimate"), default="obstacle",
                     help="a region whose calibrated interval straddles the clearance: an "
                          "obstacle (default), or judged by the point estimate alone")
    cmd.add_argument("--png", type=Path, help="write a PNG of the map and the route")
    cmd.add_argument("--json", type=Path, help="write the route as JSON")
    cmd.set_defaults(handler=cmd_route)

    cmd = sub.add_parser("calibrate", help="a checkpoint's split-conformal margin from a "
                                           "held-out split of its dataset")
    cmd.add_argument("--checkpoint", type=Path, required=True, help="generator.pt to calibrate")
    cmd.add_argument("--dataset", type=Path, required=True,
                     help="the dataset folder it was trained on")
    cmd.add_argument("--split", required=True,
                     help="the held-out split to calibrate on (the validation split; never "
                          "the training or test split)")
    cmd.add_argument("--alpha", type=_finite, required=True,
                     help="miscoverage: the interval holds the FEM value with probability "
                          ">= 1 - alpha (e.g. 0.1)")
    cmd.add_argument("--score", choices=("absolute", "relative"), required=True,
                     help="conformity score: |error|, or |error| / (predicted sag + floor) "
                          "(the training default, conf/train.yaml)")
    cmd.add_argument("--scale-floor-voxels", type=_finite, default=None,
                     help="the relative score's floor in voxels (required with relative)")
    cmd.add_argument("--group-by", default=None,
                     help="a condition field with a margin per value (e.g. material)")
    cmd.add_argument("--out", type=Path, required=True,
                     help="the calibrated checkpoint to write (never an existing file)")
    cmd.set_defaults(handler=cmd_calibrate)

    cmd = sub.add_parser("compare-margins", help="each seed's calibrated margin against the "
                                                 "seeds' ensemble mean and spread, on the "
                                                 "test split")
    cmd.add_argument("--checkpoint", type=Path, action="append", default=[], required=True,
                     help="a calibrated generator.pt, one per seed (at least 2; repeat)")
    cmd.add_argument("--dataset", type=Path, required=True,
                     help="the dataset folder they were trained and calibrated on")
    cmd.add_argument("--out", type=Path, required=True,
                     help="the Markdown report to write, its JSON beside it (never existing "
                          "files)")
    cmd.add_argument("--title", default="Margins: single seeds against their ensemble")
    cmd.set_defaults(handler=cmd_compare_margins)
    return parser


def _clearance(args) -> float:
    from defonet.planning.safety import TURTLEBOT2_CLEARANCE_M, check_clearance_m

    return check_clearance_m(TURTLEBOT2_CLEARANCE_M if args.clearance_m is None
                             else args.clearance_m)


def _check_outputs(*paths: Path | None) -> None:
    """Refuse unwritable outputs before any work (so a failure writes nothing)."""
    for path in paths:
        if path is None:
            continue
        if path.is_dir():
            raise UserError(f"output {path} is a folder")
        if path.parent != Path("") and path.parent.exists() and not path.parent.is_dir():
            raise UserError(f"output {path}: {path.parent} is not a folder")


def cmd_predict(args) -> int:
    from defonet.predictor import MESH_SUFFIXES, Predictor, json_bytes, mesh_bytes, write_atomic

    _check_outputs(args.json, args.mesh)
    if args.mesh is not None and args.mesh.suffix.lower() not in MESH_SUFFIXES:
        raise UserError(f"--mesh {args.mesh}: use one of {', '.join(MESH_SUFFIXES)}")
    if args.thickness_m is not None and args.board_thickness_m is not None:
        raise UserError("give --thickness-m (a plank) or --board-thickness-m (a foam board), "
                        "not both")
    extra = _plank_extra(args)
    extra.setdefault("thickness_m", args.board_thickness_m)
    predictor = Predictor.from_checkpoint(args.checkpoint, clearance_m=_clearance(args),
                                          precision=args.precision)
    result = predictor.predict(
        args.depth, args.camera, material=args.material, force_n=args.force_n,
        payload_kg=args.payload_kg, load_position_m=args.load_position_m, roi=args.roi,
        wheel=args.wheel, **extra,
    )
    blobs = []
    if args.mesh is not None:
        blobs.append((args.mesh, mesh_bytes(result.surface_mesh(), args.mesh)))
    if args.json is not None:
        data = {"checkpoint": str(args.checkpoint), "depth": str(args.depth),
                "model": predictor.loaded.model_name, "precision": predictor.precision,
                "precision_source": predictor.precision_source, **result.to_dict()}
        blobs.append((args.json, json_bytes(data)))
    for path, data in blobs:
        write_atomic(path, data)
    print(f"defonet predict: {predictor.loaded.model_name} model, {args.depth}")
    print(result.summary())
    print(f"precision      {predictor.precision} ({predictor.precision_source})")
    for path, _ in blobs:
        print(f"wrote {path}")
    return 0


def _physics_bridge_rows(args, clearance_m: float) -> list[dict]:
    from defonet.physics.materials import get_material
    from defonet.planning.closed_forms import robot_bridge_sag_m
    from defonet.planning.safety import assess

    for name in ("length_m", "width_m", "thickness_m"):
        value = getattr(args, name)
        if value is None or value <= 0:
            raise UserError(f"assess-bridge without --checkpoint needs a positive "
                            f"--{name.replace('_', '-')}")
    if args.material is None or args.youngs_modulus_pa is not None:
        raise UserError("assess-bridge without --checkpoint needs --material (a material of "
                        "the table; --youngs-modulus-pa is for a planks model)")
    get_material(args.material)  # an unknown material is refused before any row
    positions = args.load_position_m or [args.length_m / 2]
    rows = []
    for payload in args.payload_kg:
        for position in positions:
            if not 0 <= position <= args.length_m:
                raise UserError(f"--load-position-m {position:g} is off the {args.length_m:g} m "
                                f"span")
            sag_m, x_m = robot_bridge_sag_m(args.material, args.length_m, args.width_m,
                                            args.thickness_m, payload, position)
            verdict = assess(sag_m, clearance_m)
            rows.append({"payload_kg": payload, "load_position_m": position,
                         "max_deflection_m": sag_m, "x_m": x_m, "verdict": verdict.to_dict()})
    return rows


def _model_bridge_rows(args, clearance_m: float) -> list[dict]:
    from defonet.predictor import Predictor, assess_payloads

    for name in ("depth", "camera"):
        if getattr(args, name) is None:
            raise UserError(f"assess-bridge with --checkpoint needs --{name}")
    predictor = Predictor.from_checkpoint(args.checkpoint, clearance_m=clearance_m,
                                          precision=args.precision)
    positions = args.load_position_m or [0.1, 0.2, 0.3]
    table = assess_payloads(predictor, args.depth, args.camera, args.material, args.payload_kg,
                            positions, roi=args.roi, wheel=args.wheel, **_plank_extra(args))
    return [row.to_dict() for row in table]


def cmd_assess_bridge(args) -> int:
    from defonet.predictor import json_bytes, write_atomic

    _check_outputs(args.json)
    clearance_m = _clearance(args)
    if args.checkpoint is not None:
        source = f"model {args.checkpoint}"
        rows = _model_bridge_rows(args, clearance_m)
    else:
        source = "Euler-Bernoulli beam (physics)"
        rows = _physics_bridge_rows(args, clearance_m)
    plank = args.material or (f"E={args.youngs_modulus_pa:g} Pa"
                              if args.youngs_modulus_pa is not None else "plank")
    if args.checkpoint is not None and args.thickness_m is not None:
        plank += f", t={args.thickness_m:g} m"
    lines = [f"defonet assess-bridge: {plank}, {source}, clearance "
             f"{clearance_m * 1000:.1f} mm",
             f"{'payload kg':>10} {'load at m':>9} {'deflection mm':>13}  verdict"]
    for row in rows:
        sag = row["max_deflection_m"]
        sag_text = "unknown" if sag is None else f"{sag * 1000:.2f}"
        position = row["load_position_m"]
        position_text = "-" if position is None else f"{position:.3f}"
        interval = row["verdict"].get("interval_m")
        interval_text = "" if interval is None else "  " + _interval_mm(interval)
        lines.append(f"{row['payload_kg']:>10g} {position_text:>9} {sag_text:>13}  "
                     f"{row['verdict']['status'].upper()}{interval_text}")
    if args.json is not None:
        write_atomic(args.json, json_bytes({"material": args.material, "source": source,
                                            "clearance_m": clearance_m, "rows": rows}))
        lines.append(f"wrote {args.json}")
    print("\n".join(lines))
    return 0


def _interval_mm(interval) -> str:
    low, high = interval
    return f"[{low * 1000:.2f}, {'inf' if high is None else f'{high * 1000:.2f}'}] mm"


def cmd_route(args) -> int:
    from defonet.planning.route import DEFORMATION_SOURCES, format_route, plan_route, plot_route
    from defonet.planning.terrain import load_terrain
    from defonet.predictor import json_bytes, write_atomic

    _check_outputs(args.png, args.json)
    terrain = load_terrain(args.map)
    deformation = DEFORMATION_SOURCES[args.physics]()
    source = f"{args.physics} sink/sag"
    if args.checkpoint:
        from defonet.predictor import Predictor, model_deformation

        predictors = {}
        for item in args.checkpoint:
            kind, sep, path = item.partition("=")
            if not sep or kind not in ("bridge", "foam") or not path:
                raise UserError(f"--checkpoint {item!r}: expected bridge=PATH or foam=PATH")
            predictors[kind] = Predictor.from_checkpoint(path, precision=args.precision)
        deformation = model_deformation(predictors, args.map.parent, fallback=deformation)
        source = f"model for {', '.join(sorted(predictors))} views, else {source}"
    plan = plan_route(terrain, deformation, args.payload_kg, _clearance(args),
                      uncertain_is_obstacle=args.uncertain == "obstacle")
    if args.json is not None:
        write_atomic(args.json, json_bytes({"map": str(args.map), **plan.to_dict()}))
    if args.png is not None:
        plot_route(terrain, plan, args.png)
    print(f"defonet route: {args.map} ({source})")
    print(format_route(plan))
    for path in (args.json, args.png):
        if path is not None:
            print(f"wrote {path}")
    return 0


def cmd_calibrate(args) -> int:
    from defonet.data.dataset import open_dataset
    from defonet.models.calibration import calibrate_on_split, describe
    from defonet.models.checkpoint import load_generator, save_calibrated

    _check_outputs(args.out)
    if args.out.exists():
        raise UserError(f"--out {args.out} exists; calibrate writes a new file, choose another")
    if not 0 < args.alpha < 1:
        raise UserError(f"--alpha must lie in (0, 1), got {args.alpha:g}")
    floor = args.scale_floor_voxels
    if args.score == "relative" and (floor is None or floor <= 0):
        raise UserError("--score relative needs a positive --scale-floor-voxels (e.g. 1)")
    loaded = load_generator(args.checkpoint)
    dataset = open_dataset(args.dataset)
    _require_trained_on(loaded, args.checkpoint, dataset, args.dataset, "calibrate on")
    calibration = calibrate_on_split(loaded, dataset, args.split, args.alpha, args.score,
                                     0.0 if floor is None else floor, args.group_by,
                                     forbidden_splits=_non_calibration_splits(loaded))
    save_calibrated(args.checkpoint, args.out, calibration)
    print(f"defonet calibrate: {args.checkpoint} on {args.dataset}")
    print(describe(calibration))
    print(f"wrote {args.out}")
    return 0


def cmd_compare_margins(args) -> int:
    from defonet.data.dataset import open_dataset
    from defonet.evaluation.ensemble import compare_margins, margins_markdown
    from defonet.models.checkpoint import load_generator
    from defonet.outputs import write_text_atomic

    json_path = args.out.with_suffix(".json")
    if args.out.suffix != ".md":
        raise UserError(f"--out {args.out}: the report is Markdown, name it *.md")
    _check_outputs(args.out, json_path)
    for path in (args.out, json_path):
        if path.exists():
            raise UserError(f"{path} exists; compare-margins writes new files, choose another "
                            "--out")
    dataset = open_dataset(args.dataset)
    members = []
    for path in args.checkpoint:
        loaded = load_generator(path)
        _require_trained_on(loaded, path, dataset, args.dataset, "use")
        members.append(loaded)
    result = compare_margins(members, dataset)
    result["checkpoints"] = [str(p) for p in args.checkpoint]
    result["dataset"] = str(args.dataset)
    text = margins_markdown(result, args.title)
    write_text_atomic(json_path, json.dumps(result, indent=1) + "\n")
    write_text_atomic(args.out, text)
    print(text, end="")
    print(f"wrote {args.out} and {json_path}")
    return 0


def _require_trained_on(loaded, path: Path, dataset, dataset_arg: Path, verb: str) -> None:
    """Refuse a checkpoint whose header names another training dataset than `dataset`."""
    trained_on = loaded.extra.get("dataset_hash")
    if trained_on is not None and trained_on != dataset.hash:
        raise UserError(f"{path} was trained on dataset {str(trained_on)[:12]}, "
                        f"{dataset_arg} is {dataset.hash[:12]}: {verb} its own dataset")


def _non_calibration_splits(loaded) -> tuple[str, ...]:
    """Splits a margin must never come from: the one the checkpoint trained on, and test."""
    from defonet.data.dataset import TEST_SPLIT
    from defonet.models.calibration import trained_split

    return tuple(sorted({trained_split(loaded), TEST_SPLIT}))


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    return run_guarded(lambda: args.handler(args))


if __name__ == "__main__":
    raise SystemExit(main())
