"""The paper's scenario tables (§IV), built from per-sample rows of every method.

A row is a plain dict for one (test sample, method): `method`, `scene`, `material`,
`payload_kg`, `load_position_m`, `length_m`, `wheel`, `predicted_max_m` (the method's max
deflection or sink), `fem_max_m` (FEM continuous truth) and `pitch_m`; planks rows also carry
`youngs_modulus_pa`, `thickness_m` and `held_out` (the held-out bands the plank lies in).
Tables are nested dicts of plain numbers so they go straight into metrics.json.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from defonet.evaluation.metrics import rmse
from defonet.physics.loads import TURTLEBOT2_CLEARANCE_M

#: Robot ground clearance (paper §IV-A): deflection or sink beyond it gets the robot stuck.
CLEARANCE_M = TURTLEBOT2_CLEARANCE_M

#: Paper Table I, RMSE (cm) of the max deformation per load position (m); "Wood" is plywood.
PAPER_TABLE_I_CM: dict[tuple[str, float], dict[float, float]] = {
    ("plywood", 0.0): {0.1: 0.1, 0.2: 0.4, 0.3: 1.5},
    ("aluminium", 0.0): {0.1: 1.2, 0.2: 0.7, 0.3: 1.3},
    ("plywood", 5.0): {0.1: 2.2, 0.2: 0.8, 0.3: 9.0},
    ("aluminium", 5.0): {0.1: 0.8, 0.2: 1.4, 0.3: 2.7},
}
#: Paper's safety outcome per (material, payload): only plywood with payload is unsafe.
PAPER_SAFE: dict[tuple[str, float], bool] = {
    ("plywood", 0.0): True, ("aluminium", 0.0): True,
    ("plywood", 5.0): False, ("aluminium", 5.0): True,
}
#: Paper §IV-C: error at the point of max deformation per unseen length (voxels, cm).
PAPER_GENERALISATION: dict[float, dict[str, float]] = {
    0.9: {"error_vox": 1.0, "error_cm": 2.2},
    1.2: {"error_vox": 2.0, "error_cm": 4.4},
}
#: Paper §IV-B outcome: loaded, the robot avoids the foam; unloaded it crosses it.
PAPER_FOAM_ROUTE = {0.0: "foam", 5.0: "hard_floor"}

MATERIAL_LABELS = {"plywood": "Wood", "aluminium": "Aluminium"}


def is_safe(deflection_m: float, clearance_m: float = CLEARANCE_M) -> bool:
    """Safe while the deflection (or sink) stays under the robot's ground clearance."""
    return bool(deflection_m < clearance_m)


def nearest(value: float, choices: Sequence[float], tolerance: float) -> float | None:
    """The choice closest to `value` if it lies within `tolerance`, else None."""
    if value is None or not np.isfinite(value):
        return None
    best = min(choices, key=lambda c: abs(c - value))
    return float(best) if abs(best - value) <= tolerance else None


def methods_of(rows: list[dict]) -> list[str]:
    seen: list[str] = []
    for row in rows:
        if row["method"] not in seen:
            seen.append(row["method"])
    return seen


def _finite(rows: list[dict]) -> list[dict]:
    return [r for r in rows if np.isfinite(r["predicted_max_m"]) and np.isfinite(r["fem_max_m"])]


def _rmse_cm(rows: list[dict]) -> float:
    rows = _finite(rows)
    if not rows:
        return math.nan
    return 100.0 * rmse([r["predicted_max_m"] for r in rows], [r["fem_max_m"] for r in rows])


def _key(material: str, payload_kg: float, position_m: float | None = None) -> str:
    base = f"{material}_payload{payload_kg:g}kg"
    return base if position_m is None else f"{base}_at{round(position_m * 100):d}cm"


def bridge_table(rows: list[dict], materials: Sequence[str] = ("plywood", "aluminium"),
                 payloads_kg: Sequence[float] = (0.0, 5.0),
                 positions_m: Sequence[float] = (0.1, 0.2, 0.3),
                 position_tolerance_m: float = 0.005, payload_tolerance_kg: float = 0.05,
                 clearance_m: float = CLEARANCE_M) -> dict:
    """Table I (RMSE cm per material x payload x load position) and the safety verdicts.

    Only the paper's cases count: the rows marked `robot_case` where any is (random-load test
    samples stay out), placed by their case's nominal position (`case_position_m`; the load
    itself stands within the dataset's jitter of it), else by the load position within 5 mm.
    A cell is an RMSE over its draws, with how many draws' verdicts match the FEM's.
    """
    methods = methods_of(rows)
    if any(row.get("robot_case") for row in rows):
        rows = [row for row in rows if row.get("robot_case")]
    binned: dict[tuple[str, float, float], list[dict]] = {}
    for row in rows:
        payload = nearest(row.get("payload_kg"), payloads_kg, payload_tolerance_kg)
        nominal = row.get("case_position_m")
        position = nearest(row.get("load_position_m") if nominal is None else nominal,
                           positions_m, position_tolerance_m)
        if row.get("material") in materials and payload is not None and position is not None:
            binned.setdefault((row["material"], payload, position), []).append(row)
    cells, verdicts = {}, {}
    for material in materials:
        for payload in payloads_kg:
            case_rows: list[dict] = []
            for position in positions_m:
                cell_rows = binned.get((material, float(payload), float(position)), [])
                case_rows += cell_rows
                cells[_key(material, payload, position)] = _table_cell(
                    cell_rows, methods, material, payload, position, clearance_m)
            verdicts[_key(material, payload)] = _verdict(case_rows, methods, material, payload,
                                                         clearance_m)
    return {"cells": cells, "verdicts": verdicts,
            "verdicts_correct": _verdict_accuracy(verdicts, methods),
            "clearance_m": clearance_m}


def verdict_agreement(rows: list[dict], clearance_m: float = CLEARANCE_M) -> dict:
    """{agree, n}: how many rows' predicted verdict (safe below the clearance) is the FEM's."""
    mine = _finite(rows)
    agree = sum(is_safe(r["predicted_max_m"], clearance_m) == is_safe(r["fem_max_m"], clearance_m)
                for r in mine)
    return {"agree": int(agree), "n": len(mine)}


def _table_cell(rows, methods, material, payload, position, clearance_m) -> dict:
    paper = PAPER_TABLE_I_CM.get((material, float(payload)), {}).get(float(position), math.nan)
    per_method = [r for r in rows if r["method"] == methods[0]] if methods else []
    return {
        "material": material, "payload_kg": float(payload), "position_m": float(position),
        "n": len(per_method),
        "rmse_cm": {m: _rmse_cm([r for r in rows if r["method"] == m]) for m in methods},
        "agreement": {m: verdict_agreement([r for r in rows if r["method"] == m], clearance_m)
                      for m in methods},
        "paper_rmse_cm": paper,
    }


def _by_draw(rows: list[dict]) -> dict:
    """Rows grouped by their case draw (`case_draw`; data without draws is one draw)."""
    draws: dict = {}
    for row in rows:
        draws.setdefault(row.get("case_draw"), []).append(row)
    return draws


def _worst_m(rows: list[dict], key: str) -> float:
    values = [r[key] for r in rows if np.isfinite(r[key])]
    return max(values) if values else math.nan


def _draw_agreement(rows: list[dict], clearance_m: float) -> dict:
    """{agree, n} over the rows' draws: a draw's verdict comes from its worst predicted
    deflection, the FEM's from its worst FEM deflection."""
    draws = _by_draw(rows)
    agree = sum(is_safe(_worst_m(d, "predicted_max_m"), clearance_m)
                == is_safe(_worst_m(d, "fem_max_m"), clearance_m) for d in draws.values())
    return {"agree": int(agree), "n": len(draws)}


def _verdict(rows, methods, material, payload, clearance_m) -> dict:
    """A case is unsafe if any of its load positions deflects beyond the clearance. Each draw
    of the case gets its own verdict; the case is judged right when every draw's matches the
    FEM's for that draw. The worst figures are over all draws."""
    out = {"material": material, "payload_kg": float(payload), "paper_safe": PAPER_SAFE.get(
        (material, float(payload)))}
    reference = [r for r in rows if r["method"] == methods[0]] if methods else []
    out["n"] = len(reference)
    out["draws"] = len(_by_draw(reference))
    out["fem_worst_m"] = _worst_m(reference, "fem_max_m")
    out["fem_safe"] = (is_safe(out["fem_worst_m"], clearance_m)
                       if np.isfinite(out["fem_worst_m"]) else None)
    out["predicted_worst_m"], out["predicted_safe"], out["correct"] = {}, {}, {}
    out["agreement"] = {}
    for method in methods:
        mine = _finite([r for r in rows if r["method"] == method])
        agreement = _draw_agreement(mine, clearance_m)
        worst = _worst_m(mine, "predicted_max_m")
        out["predicted_worst_m"][method] = worst
        out["predicted_safe"][method] = is_safe(worst, clearance_m) if mine else None
        out["agreement"][method] = agreement
        out["correct"][method] = (None if not mine or out["fem_safe"] is None
                                  else agreement["agree"] == agreement["n"])
    return out


def _verdict_accuracy(verdicts: dict, methods: list[str]) -> dict:
    accuracy = {}
    for method in methods:
        judged = [v["correct"][method] for v in verdicts.values() if v["correct"][method] is not None]
        accuracy[method] = {"correct": int(sum(judged)), "cases": len(judged)}
    return accuracy


def foam_table(rows: list[dict], payloads_kg: Sequence[float] = (0.0, 5.0),
               payload_tolerance_kg: float = 0.05, clearance_m: float = CLEARANCE_M) -> dict:
    """Sink per wheel x payload (predicted vs FEM), obstacle verdicts and the route choice.

    Only the paper's cases count (rows marked `robot_case`, where the rows say): random test
    paths at a payload near 0 or 5 kg stand on other boards and thicknesses."""
    methods = methods_of(rows)
    if any("robot_case" in row for row in rows):
        rows = [row for row in rows if row.get("robot_case")]
    groups: dict[tuple[str, float], list[dict]] = {}
    for row in rows:
        payload = nearest(row.get("payload_kg"), payloads_kg, payload_tolerance_kg)
        if payload is not None and row.get("wheel"):
            groups.setdefault((str(row["wheel"]), payload), []).append(row)
    cells = {}
    for (wheel, payload), group in sorted(groups.items()):
        reference = [r for r in group if r["method"] == methods[0]]
        fem_sink = float(np.mean([r["fem_max_m"] for r in reference]))
        cell = {"wheel": wheel, "payload_kg": payload, "n": len(reference),
                "fem_sink_m": fem_sink, "fem_obstacle": not is_safe(fem_sink, clearance_m),
                "predicted_sink_m": {}, "rmse_cm": {}, "predicted_obstacle": {},
                "agreement": {}}
        for method in methods:
            mine = _finite([r for r in group if r["method"] == method])
            sink = float(np.mean([r["predicted_max_m"] for r in mine])) if mine else math.nan
            cell["predicted_sink_m"][method] = sink
            cell["rmse_cm"][method] = _rmse_cm(mine)
            cell["predicted_obstacle"][method] = None if not mine else not is_safe(sink, clearance_m)
            cell["agreement"][method] = verdict_agreement(mine, clearance_m)
        cells[f"{wheel}_payload{payload:g}kg"] = cell
    return {"cells": cells, "routes": _routes(cells, rows, methods, payloads_kg,
                                              payload_tolerance_kg, clearance_m),
            "clearance_m": clearance_m}


def _routes(cells: dict, rows: list[dict], methods: list[str], payloads_kg: Sequence[float],
            payload_tolerance_kg: float, clearance_m: float) -> dict:
    """Foam is an obstacle for a payload if any wheel sinks beyond the clearance (the route
    from the cells' mean sinks), and per draw of the cases: how many draws' routes match the
    FEM's for that draw."""
    routes = {}
    for payload in payloads_kg:
        mine = [c for c in cells.values() if c["payload_kg"] == float(payload)]
        if not mine:
            continue
        entry = {"fem": "hard_floor" if any(c["fem_obstacle"] for c in mine) else "foam",
                 "paper": PAPER_FOAM_ROUTE.get(float(payload)), "agreement": {}}
        at_payload = [r for r in rows if r.get("wheel") and nearest(
            r.get("payload_kg"), payloads_kg, payload_tolerance_kg) == float(payload)]
        for method in methods:
            flags = [c["predicted_obstacle"][method] for c in mine]
            entry[method] = None if any(f is None for f in flags) else (
                "hard_floor" if any(flags) else "foam")
            entry["agreement"][method] = _draw_agreement(
                _finite([r for r in at_payload if r["method"] == method]), clearance_m)
        routes[f"payload{payload:g}kg"] = entry
    return routes


def generalisation_table(rows: list[dict], payloads_kg: Sequence[float] = (0.0, 5.0),
                         payload_tolerance_kg: float = 0.05) -> dict:
    """Mean |predicted - FEM| max deflection per unseen length (voxels and cm) and per payload."""
    methods = methods_of(rows)
    lengths = sorted({round(float(r["length_m"]), 3) for r in rows
                      if r.get("length_m") is not None})
    table = {}
    for length in lengths:
        at_length = [r for r in rows if r.get("length_m") is not None
                     and round(float(r["length_m"]), 3) == length]
        paper = PAPER_GENERALISATION.get(round(length, 2), {})
        entry = {"length_m": length, "n": len([r for r in at_length if r["method"] == methods[0]]),
                 "paper_error_vox": paper.get("error_vox", math.nan),
                 "paper_error_cm": paper.get("error_cm", math.nan),
                 **_errors(at_length, methods), "by_payload": {}}
        for payload in payloads_kg:
            mine = [r for r in at_length
                    if nearest(r.get("payload_kg"), payloads_kg, payload_tolerance_kg) == payload]
            if mine:
                entry["by_payload"][f"payload{payload:g}kg"] = _errors(mine, methods)
        table[f"length{round(length * 100):d}cm"] = entry
    return table


def _errors(rows: list[dict], methods: list[str]) -> dict:
    vox, cm = {}, {}
    for method in methods:
        mine = _finite([r for r in rows if r["method"] == method])
        errors_m = np.asarray([abs(r["predicted_max_m"] - r["fem_max_m"]) for r in mine])
        pitches = np.asarray([r["pitch_m"] for r in mine])
        vox[method] = float(np.mean(errors_m / pitches)) if mine else math.nan
        cm[method] = float(100 * np.mean(errors_m)) if mine else math.nan
    return {"error_vox": vox, "error_cm": cm}


#: Held-out-planks targets: mean max-deflection error, verdicts right, interval coverage.
PLANKS_TARGET_ERROR_VOX = 0.15
PLANKS_TARGET_VERDICTS = 0.95
PLANKS_TARGET_COVERAGE = 0.85
#: Labels of the held-out bands (dataset.held_out fields).
BAND_LABELS = {"youngs_modulus_pa": "E band", "thickness_m": "t band"}


def planks_table(rows: list[dict], calibrations: Mapping | None = None,
                 clearance_m: float = CLEARANCE_M) -> dict:
    """The held-out planks (every test plank inside a held-out band of E or t) and the paper's
    two planks through the planks model.

    Per group (each band, and all held-out planks): the mean |predicted - FEM| max deflection
    (voxels, cm), the point verdicts matching the FEM, the FEM-unsafe planks called safe; for a
    calibrated method its interval coverage and three-way verdicts (`coverage_summary`:
    uncertain is no error). `named` is Table I on the named planks (`bridge_table`)."""
    # here, not at the top: the report stage's markdown reads this module without the models
    from defonet.evaluation.coverage import coverage_summary

    methods = methods_of(rows)
    calibrations = calibrations or {}
    held = [r for r in rows if r.get("held_out")]
    groups = {"all": held}
    for band in sorted({b for r in held for b in r["held_out"]}):
        groups[band] = [r for r in held if band in r["held_out"]]
    out = {}
    for name, group in groups.items():
        entry = {"label": "all held-out" if name == "all" else BAND_LABELS.get(name, name),
                 "n": len([r for r in group if methods and r["method"] == methods[0]]),
                 **_errors(group, methods), "verdicts": {}, "intervals": {}}
        for method in methods:
            mine = _finite([r for r in group if r["method"] == method])
            right = sum(is_safe(r["predicted_max_m"], clearance_m) == is_safe(r["fem_max_m"],
                                                                              clearance_m)
                        for r in mine)
            missed = sum(is_safe(r["predicted_max_m"], clearance_m)
                         and not is_safe(r["fem_max_m"], clearance_m) for r in mine)
            entry["verdicts"][method] = {"correct": int(right), "cases": len(mine),
                                         "fem_unsafe_called_safe": int(missed)}
            calibration = calibrations.get(method)
            if calibration is not None and mine:
                entry["intervals"][method] = coverage_summary(calibration, mine, clearance_m)
        out[name] = entry
    named = [r for r in rows if r.get("robot_case")]
    return {"held_out": out, "named": bridge_table(named, clearance_m=clearance_m),
            "clearance_m": clearance_m}


def planks_targets(table: dict, method: str = "gan") -> list[dict]:
    """The held-out planks' targets, each {target, measured, met} (met None: not measured)."""
    entry = table.get("held_out", {}).get("all")
    if not entry or not entry.get("n"):
        return []
    error = entry["error_vox"].get(method)
    verdicts = entry["verdicts"].get(method) or {}
    interval = entry["intervals"].get(method)
    out = [{"target": f"held-out planks: max-deflection error <= {PLANKS_TARGET_ERROR_VOX} voxel",
            "measured": error,
            "met": None if error is None or not math.isfinite(error)
            else error <= PLANKS_TARGET_ERROR_VOX}]
    if interval is not None:
        counts = interval["verdicts"]
        judged = counts.get("safe", 0) + counts.get("unsafe", 0) + counts.get("uncertain", 0)
        wrong = interval["fem_unsafe_called_safe"] + interval["fem_safe_called_unsafe"]
        share = (judged - wrong) / judged if judged else None
        out.append({"target": f"held-out planks: verdicts not wrong >= "
                              f"{PLANKS_TARGET_VERDICTS:.0%}, no FEM-unsafe called safe",
                    "measured": share,
                    "met": None if share is None else (
                        share >= PLANKS_TARGET_VERDICTS
                        and interval["fem_unsafe_called_safe"] == 0)})
        coverage = interval.get("coverage")
        out.append({"target": f"held-out planks: interval coverage >= "
                              f"{PLANKS_TARGET_COVERAGE:.0%}",
                    "measured": coverage,
                    "met": None if coverage is None else coverage >= PLANKS_TARGET_COVERAGE})
    elif verdicts.get("cases"):
        share = verdicts["correct"] / verdicts["cases"]
        out.append({"target": f"held-out planks: point verdicts right >= "
                              f"{PLANKS_TARGET_VERDICTS:.0%}, no FEM-unsafe called safe",
                    "measured": share,
                    "met": share >= PLANKS_TARGET_VERDICTS
                    and verdicts["fem_unsafe_called_safe"] == 0})
    return out


#: The paper's three experiments (§IV), each with its own table(s).
SCENARIOS = ("bridge", "foam", "generalisation")
#: Scenarios beyond the paper with a table of their own.
BEYOND_PAPER = ("planks",)


def paper_scenario(configured: str, scenes: set[str]) -> str | None:
    """The paper scenario whose tables a report adds: the configured one, else the one the
    samples' simulated scene implies; None for data of another kind (imported COMSOL sweeps),
    whose bodies and loads no paper table describes."""
    if configured in SCENARIOS or configured in BEYOND_PAPER:
        return configured
    if scenes == {"foam"}:
        return "foam"
    if scenes == {"bridge"}:
        return "bridge"
    return None


def scenario_tables(scenario: str | None, rows: list[dict],
                    clearance_m: float = CLEARANCE_M, calibrations: Mapping | None = None) -> dict:
    """The table(s) for one scenario: "bridge", "foam", "generalisation" or "planks" (none
    otherwise). `calibrations` (method → Calibration or None) give planks its coverage."""
    if scenario == "planks":
        return {"planks": planks_table(rows, calibrations, clearance_m)}
    if scenario == "bridge":
        return {"table_i": bridge_table(rows, clearance_m=clearance_m)}
    if scenario == "foam":
        return {"foam": foam_table(rows, clearance_m=clearance_m)}
    if scenario == "generalisation":
        return {"generalisation": generalisation_table(rows)}
    return {}
