"""Markdown of an evaluation: one experiment's summary.md and the joined reports/summary.md,
the paper's numbers beside ours; and the strict-JSON form the report files use."""

from __future__ import annotations

import math

import numpy as np

from defonet.evaluation import scenarios


def json_safe(value):
    """NaN/inf become null (strict JSON; DVC reads it), numpy scalars become Python numbers."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def _fmt(value, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, float)):
        return f"{value:.{digits}f}"
    return str(value)


def _safe_word(value) -> str:
    return "—" if value is None else ("safe" if value else "UNSAFE")


def _method_order(names) -> list[str]:
    preferred = ["gan", "autoencoder", "no_deformation", "euler_bernoulli", "target_grid"]
    return [n for n in preferred if n in names] + [n for n in names if n not in preferred]


def methods_markdown(metrics_json: dict) -> list[str]:
    methods = metrics_json.get("methods", {})
    lines = ["| method | IoU | unseen IoU | surface ratio | Chamfer (mm) | defl. err vs FEM (vox) "
             "| (cm) | vs target (vox) | location err (cm) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name in _method_order(methods):
        s = methods[name]
        lines.append(
            f"| {name} | {_fmt(s.get('iou_mean'), 3)} | {_fmt(s.get('unseen_iou_mean'), 3)} "
            f"| {_fmt(s.get('surface_ratio_mean'), 2)} "
            f"| {_fmt(scale(s.get('chamfer_m_mean'), 1e3))} "
            f"| {_fmt(s.get('deflection_error_vox_mean'))} "
            f"| {_fmt(scale(s.get('deflection_error_m_mean'), 100))} "
            f"| {_fmt(s.get('deflection_error_vs_target_vox_mean'))} "
            f"| {_fmt(scale(s.get('location_error_m_mean'), 100))} |")
    return lines


def scale(value, factor):
    return None if value is None or not math.isfinite(value) else value * factor


def margins_markdown(metrics_json: dict) -> list[str]:
    margins = metrics_json.get("gan_vs_baselines", {})
    if not margins:
        return ["No baseline results to compare."]
    if all(_fmt(m.get("baseline_error_vox")) == "—" for m in margins.values()):
        return ["No deflection to compare: the samples carry no FEM deflection (imported data)."]
    lines = ["| baseline | baseline err (vox) | GAN err (vox) | GAN better by (vox) | ratio |",
             "|---|---|---|---|---|"]
    for name in _method_order(margins):
        m = margins[name]
        lines.append(f"| {name} | {_fmt(m['baseline_error_vox'])} | {_fmt(m['model_error_vox'])} "
                     f"| {_fmt(m['improvement_vox'])} | {_fmt(m['ratio'])}× |")
    return lines


def _paper_order(item) -> tuple[int, str]:
    """Rows in the paper's order (wood, aluminium; unloaded first), other cases after."""
    (material, payload), _ = item
    order = list(scenarios.PAPER_TABLE_I_CM)
    key = (material, float(payload))
    return (order.index(key) if key in order else len(order), f"{material}{payload}")


def table_i_markdown(table: dict, methods: list[str]) -> list[str]:
    """Table I as in the paper (rows material x payload, columns 10/20/30 cm): paper, then ours."""
    positions = sorted({c["position_m"] for c in table["cells"].values()})
    lines = ["RMSE (cm) of the predicted max deformation vs the FEM, per load position, over "
             "the cell's n draws (load within the dataset's jitter of the position, own depth "
             "noise); in brackets, the draws whose verdict (safe below the clearance) matches "
             "the FEM's:", "",
             "| case | method | " + " | ".join(f"{round(p * 100)} cm" for p in positions) + " |",
             "|" + "---|" * (2 + len(positions))]
    cases: dict[tuple, dict] = {}
    for cell in table["cells"].values():
        cases.setdefault((cell["material"], cell["payload_kg"]), {})[cell["position_m"]] = cell
    for (material, payload), by_position in sorted(cases.items(), key=_paper_order):
        label = (f"{scenarios.MATERIAL_LABELS.get(material, material)} - "
                 f"{'payload' if payload else 'no payload'}")
        counts = "/".join(str(by_position.get(p, {}).get("n", 0)) for p in positions)
        lines.append(f"| {label} (n={counts}) | paper | " + " | ".join(
            _fmt(by_position.get(p, {}).get("paper_rmse_cm"), 1) for p in positions) + " |")
        for method in methods:
            lines.append(f"| | {method} | " + " | ".join(
                _fmt(by_position.get(p, {}).get("rmse_cm", {}).get(method))
                + _agreement(by_position.get(p, {}).get("agreement", {}).get(method))
                for p in positions) + " |")
    lines += ["", f"Safety verdicts (safe if max deflection < {table['clearance_m']} m; worst over "
              "the positions and draws, in brackets the draws judged as the FEM judges them; a "
              "case is right when every draw is):", "",
              "| case | paper | FEM worst (cm) | FEM | " + " | ".join(
                  f"{m} (cm / verdict)" for m in methods) + " |",
              "|" + "---|" * (4 + len(methods))]
    for verdict in sorted(table["verdicts"].values(),
                          key=lambda v: _paper_order(((v["material"], v["payload_kg"]), None))):
        label = (f"{scenarios.MATERIAL_LABELS.get(verdict['material'], verdict['material'])} - "
                 f"{'payload' if verdict['payload_kg'] else 'no payload'}")
        cells = [f"{_fmt(scale(verdict['predicted_worst_m'].get(m), 100))} / "
                 f"{_safe_word(verdict['predicted_safe'].get(m))}"
                 f"{_agreement(verdict.get('agreement', {}).get(m))}"
                 f"{'' if verdict['correct'].get(m) in (None, True) else ' ✗'}" for m in methods]
        lines.append(f"| {label} | {_safe_word(verdict['paper_safe'])} | "
                     f"{_fmt(scale(verdict['fem_worst_m'], 100))} | "
                     f"{_safe_word(verdict['fem_safe'])} | " + " | ".join(cells) + " |")
    correct = table.get("verdicts_correct", {})
    lines += ["", "Verdicts matching the FEM: " + ", ".join(
        f"{m} {correct[m]['correct']}/{correct[m]['cases']}" for m in methods if m in correct)]
    return lines


def _agreement(entry: dict | None) -> str:
    """' (4/5)': the draws whose verdict matches the FEM's; '' where none were judged."""
    return f" ({entry['agree']}/{entry['n']})" if entry and entry.get("n") else ""


def foam_markdown(table: dict, methods: list[str]) -> list[str]:
    lines = [f"Sink per wheel and payload (cm; obstacle if sink ≥ {table['clearance_m']} m), "
             "mean and RMSE over the cell's n draws (wheel within the dataset's jitter of the "
             "board's centre, own depth noise); in brackets, the draws whose obstacle verdict "
             "matches the FEM's:", "",
             "| wheel | payload (kg) | n | FEM sink | " + " | ".join(
                 f"{m} sink / RMSE" for m in methods) + " | FEM obstacle | " + " | ".join(
                 f"{m} obstacle" for m in methods) + " |",
             "|" + "---|" * (5 + 2 * len(methods))]
    for cell in table["cells"].values():
        lines.append(
            f"| {cell['wheel']} | {_fmt(cell['payload_kg'], 0)} | {cell['n']} | "
            f"{_fmt(scale(cell['fem_sink_m'], 100))} | " + " | ".join(
                f"{_fmt(scale(cell['predicted_sink_m'].get(m), 100))} / "
                f"{_fmt(cell['rmse_cm'].get(m))}" for m in methods)
            + f" | {_fmt(cell['fem_obstacle'])} | "
            + " | ".join(_fmt(cell['predicted_obstacle'].get(m))
                         + _agreement(cell.get("agreement", {}).get(m)) for m in methods) + " |")
    lines += ["", "| payload | paper route | FEM route | " + " | ".join(methods) + " |",
              "|" + "---|" * (3 + len(methods))]
    for name, route in table["routes"].items():
        lines.append(f"| {name} | {_fmt(route.get('paper'))} | {route['fem']} | "
                     + " | ".join(_fmt(route.get(m))
                                  + _agreement(route.get("agreement", {}).get(m))
                                  for m in methods) + " |")
    return lines


def generalisation_markdown(table: dict, methods: list[str]) -> list[str]:
    lines = ["Error at the point of max deformation on unseen lengths (|predicted − FEM|):", "",
             "| length | n | paper (vox / cm) | " + " | ".join(
                 f"{m} (vox / cm)" for m in methods) + " |", "|" + "---|" * (3 + len(methods))]
    for entry in table.values():
        lines.append(
            f"| {entry['length_m']:.2f} m | {entry['n']} | {_fmt(entry['paper_error_vox'], 0)} / "
            f"{_fmt(entry['paper_error_cm'], 1)} | " + " | ".join(
                f"{_fmt(entry['error_vox'].get(m))} / {_fmt(entry['error_cm'].get(m))}"
                for m in methods) + " |")
    return lines


def planks_markdown(table: dict, methods: list[str]) -> list[str]:
    """The held-out planks per band (error, verdicts, coverage), then the named planks."""
    lines = ["Test planks inside a held-out band of E or t (training never saw them): mean "
             "|predicted - FEM| max deflection, point verdicts matching the FEM (FEM-unsafe "
             "called safe), and a calibrated method's interval coverage and safe / unsafe / "
             "uncertain counts.", "",
             "| planks | n | method | error (vox / cm) | verdicts right | FEM-unsafe called "
             "safe | coverage | safe / unsafe / uncertain |", "|---|---|---|---|---|---|---|---|"]
    for entry in table.get("held_out", {}).values():
        for method in methods:
            verdicts = entry["verdicts"].get(method) or {}
            interval = entry["intervals"].get(method)
            counts = (f"{interval['verdicts']['safe']} / {interval['verdicts']['unsafe']} / "
                      f"{interval['verdicts']['uncertain']}") if interval else "—"
            coverage = (None if interval is None or interval.get("coverage") is None
                        else 100 * interval["coverage"])
            called = (f"{interval['fem_unsafe_called_safe']} (interval), "
                      f"{verdicts.get('fem_unsafe_called_safe')} (point)" if interval
                      else str(verdicts.get("fem_unsafe_called_safe", "—")))
            lines.append(
                f"| {entry['label']} | {entry['n']} | {method} | "
                f"{_fmt(entry['error_vox'].get(method))} / {_fmt(entry['error_cm'].get(method))} "
                f"| {verdicts.get('correct', '—')}/{verdicts.get('cases', '—')} | {called} | "
                f"{_fmt(coverage, 1)}{'%' if coverage is not None else ''} | {counts} |")
    named = table.get("named")
    if named and any(c["n"] for c in named.get("cells", {}).values()):
        lines += ["", "The paper's two planks (named points of the test split) through the "
                  "planks model:", ""] + table_i_markdown(named, methods)
    return lines


def scenario_markdown(metrics_json: dict) -> list[str]:
    tables = metrics_json.get("scenario_tables", {})
    methods = _method_order(metrics_json.get("methods", {}))
    lines: list[str] = []
    if "table_i" in tables:
        lines += ["### Table I — bridge (paper §IV-A)", ""] + table_i_markdown(
            tables["table_i"], methods)
    if "foam" in tables:
        lines += ["### Foam sink and route (paper §IV-B)", ""] + foam_markdown(
            tables["foam"], methods)
    if "generalisation" in tables:
        lines += ["### Generalisation to unseen lengths (paper §IV-C)", ""] + \
            generalisation_markdown(tables["generalisation"], methods)
    if "planks" in tables:
        lines += ["### Held-out planks (beyond the paper)", ""] + planks_markdown(
            tables["planks"], methods)
    if not lines:
        lines = [f"No paper table: scenario `{metrics_json.get('scenario')}` is none of the "
                 f"paper's ({', '.join(scenarios.SCENARIOS)}).", ""]
    return lines


def intervals_markdown(metrics_json: dict) -> list[str]:
    """The calibrated intervals on the evaluated split: coverage beside the nominal level."""
    intervals = metrics_json.get("intervals") or {}
    if not intervals:
        return []
    lines = ["| method | nominal | coverage | n | width at clearance (cm) | median width (cm) | "
             "safe / unsafe / uncertain | FEM-unsafe called safe |", "|---|---|---|---|---|---|---|---|"]
    notes = []
    for method in _method_order(intervals):
        entry = intervals[method]
        if not entry.get("calibrated"):
            notes.append(f"- {method}: {entry.get('note')}.")
            continue
        counts = entry["verdicts"]
        lines.append(
            f"| {method} | {_fmt(100 * entry['nominal'], 0)}% | "
            f"{_fmt(None if entry['coverage'] is None else 100 * entry['coverage'], 1)}% | "
            f"{entry['n']} | {_fmt(entry['width_at_clearance_cm'])} | "
            f"{_fmt(entry['median_width_cm'])} | {counts['safe']} / {counts['unsafe']} / "
            f"{counts['uncertain']} | {entry['fem_unsafe_called_safe']} of "
            f"{entry['fem_unsafe']} |")
    lines += ["", "Split-conformal intervals from each checkpoint's calibration (its validation "
              "split, disjoint from these samples); width = the full interval, 2 × half-width. "
              "A verdict is uncertain when the interval straddles the clearance."] + notes
    return lines


def experiment_markdown(metrics_json: dict) -> str:
    env = metrics_json.get("environment", {})
    lines = [
        f"# Evaluation: {metrics_json['experiment']}", "",
        f"Scenario `{metrics_json['scenario']}`, split `{metrics_json['split']}`, "
        f"{metrics_json['n_samples']} samples, readout `{metrics_json['readout_kind']}`, "
        f"grid {metrics_json['grid']['resolution']}³ at {metrics_json['grid']['pitch_m'] * 100:.2f} "
        f"cm/voxel. Profile `{metrics_json.get('profile')}`; {env.get('platform')}, "
        f"{env.get('cpu') or str(env.get('cpu_count')) + ' CPUs'}, torch {env.get('torch')}.", "",
        f"- {metrics_json['binary_rule']}.", f"- {metrics_json['chamfer_rule']}.",
        *([f"- {metrics_json['realism_rule']}."] if metrics_json.get("realism_rule") else []),
        "- Deflection errors are |predicted − FEM continuous max deflection|; `vs target` compares "
        "with the target grid's own readout; `target_grid` is that readout vs the FEM (the bound "
        "no model trained on these grids can beat).", "",
        "## Methods", "", *methods_markdown(metrics_json), "",
        "## GAN vs baselines (mean max-deflection error)", "", *margins_markdown(metrics_json), "",
        "## Scenario", "", *scenario_markdown(metrics_json), "",
        *(["## Calibrated intervals (split conformal)", "", *intervals_markdown(metrics_json), ""]
          if metrics_json.get("intervals") else []),
        *targets_markdown({metrics_json["experiment"]: metrics_json}),
    ]
    plots_written = metrics_json.get("plots", [])
    if plots_written:
        lines += ["## Plots", ""] + [f"- [{p}]({p})" for p in plots_written] + [""]
    return "\n".join(lines)


#: The issue's acceptance targets on the default profile.
GENERALISATION_TARGET_VOX = 0.5


def targets(experiments: dict[str, dict]) -> list[dict]:
    """Each acceptance target with the measured value and whether it is met (None: no data)."""
    out = []
    for name, data in experiments.items():
        margin = data.get("gan_vs_baselines", {}).get("no_deformation")
        if margin:
            out.append({"target": f"{name}: GAN beats no-deformation on max-deflection error",
                        "measured": f"{_fmt(margin['model_error_vox'])} vs "
                                    f"{_fmt(margin['baseline_error_vox'])} vox",
                        "met": margin.get("model_beats_baseline")})
        tables = data.get("scenario_tables", {})
        correct = tables.get("table_i", {}).get("verdicts_correct", {}).get("gan")
        if correct:
            out.append({"target": f"{name}: safety verdicts right for the four paper cases",
                        "measured": f"{correct['correct']}/{correct['cases']} (of 4)",
                        "met": correct["cases"] == 4 and correct["correct"] == 4})
        for row in scenarios.planks_targets(tables.get("planks", {})):
            measured = row["measured"]
            out.append({"target": f"{name}: {row['target']}",
                        "measured": _fmt(measured, 3) if measured is not None else "—",
                        "met": row["met"]})
        for entry in tables.get("generalisation", {}).values():
            error = entry.get("error_vox", {}).get("gan")
            if entry.get("paper_error_vox") is None:
                continue
            out.append({"target": f"{name}: error ≤ {GENERALISATION_TARGET_VOX} voxel at "
                                  f"{entry['length_m']:.2f} m (paper {entry['paper_error_vox']:g})",
                        "measured": f"{_fmt(error)} vox",
                        "met": None if error is None else error <= GENERALISATION_TARGET_VOX})
    return out


#: The paper's planks through the planks model: at most this much worse than the bridge model.
NAMED_PLANKS_MARGIN_VOX = 0.05


def _table_i_error_vox(data: dict, table: dict | None, method: str = "gan") -> float | None:
    """Mean of a Table I's per-cell RMSE, in voxels of the experiment's grid."""
    pitch_m = (data.get("grid") or {}).get("pitch_m")
    values = [c["rmse_cm"].get(method) for c in (table or {}).get("cells", {}).values()
              if c.get("n")]
    values = [v for v in values if v is not None and math.isfinite(v)]
    if not values or not pitch_m:
        return None
    return float(sum(values) / len(values) / (100 * pitch_m))


def named_planks_error_vox(experiments: dict[str, dict],
                           method: str = "gan") -> tuple[float | None, float | None]:
    """(planks model, bridge model): a method's mean Table I RMSE in voxels on the paper's two
    planks, None where an experiment or its table is missing."""
    bridge = next((d for d in experiments.values()
                   if "table_i" in d.get("scenario_tables", {})), None)
    planks = next((d for d in experiments.values()
                   if "planks" in d.get("scenario_tables", {})), None)
    ours = None if planks is None else _table_i_error_vox(
        planks, planks["scenario_tables"]["planks"].get("named"), method)
    theirs = None if bridge is None else _table_i_error_vox(
        bridge, bridge["scenario_tables"]["table_i"], method)
    return ours, theirs


def named_planks_target(experiments: dict[str, dict]) -> list[dict]:
    """The paper's planks through the planks model against the bridge model's Table I."""
    ours, theirs = named_planks_error_vox(experiments)
    if ours is None or theirs is None:
        return []
    return [{"target": f"planks: the paper's planks within {NAMED_PLANKS_MARGIN_VOX} voxel of "
                       f"the bridge model (Table I RMSE)",
             "measured": f"{_fmt(ours, 3)} vs {_fmt(theirs, 3)} vox",
             "met": ours <= theirs + NAMED_PLANKS_MARGIN_VOX}]


def targets_markdown(experiments: dict[str, dict]) -> list[str]:
    rows = targets(experiments) + named_planks_target(experiments)
    if not rows:
        return []
    lines = ["## Targets", "", "| target | measured | met |", "|---|---|---|"]
    for row in rows:
        word = "—" if row["met"] is None else ("yes" if row["met"] else "**no**")
        lines.append(f"| {row['target']} | {row['measured']} | {word} |")
    return lines + [""]


def summary_markdown(experiments: dict[str, dict], environment: dict | None = None,
                     profile: str | None = None) -> str:
    environment = environment or next(
        (m.get("environment") for m in experiments.values() if m.get("environment")), {})
    profiles = sorted({str(m.get("profile")) for m in experiments.values()})
    lines = [
        "# Defo-Net reproduction: summary", "",
        f"Profile: `{profile or ', '.join(profiles) or 'unknown'}`. Hardware: "
        f"{environment.get('platform')}, "
        f"{environment.get('cpu') or str(environment.get('cpu_count')) + ' CPUs'}, "
        f"GPU {environment.get('cuda') or 'none'}; "
        f"Python {environment.get('python')}, torch {environment.get('torch')}.", "",
        "Paper numbers are beside ours in every table (Table I in cm; §IV-C: 1 voxel / 2.2 cm "
        "at 0.9 m and 2 voxels / 4.4 cm at 1.2 m).", "",
    ]
    lines += targets_markdown(experiments)
    if not experiments:
        lines += ["No evaluated experiments found (run `python src/evaluate.py "
                  "+experiment=NAME` first).", ""]
    for name, data in experiments.items():
        lines += [f"## {name}", "", f"{data.get('n_samples')} test samples, readout "
                  f"`{data.get('readout_kind')}`. {data.get('binary_rule')}.", "",
                  *methods_markdown(data), "", "GAN vs baselines:", "",
                  *margins_markdown(data), "", *scenario_markdown(data), "",
                  *(["Calibrated intervals (split conformal):", "", *intervals_markdown(data),
                     ""] if data.get("intervals") else [])]
    return "\n".join(lines)


