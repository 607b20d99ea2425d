"""The ablation aggregate: metrics of complete trials grouped by one parameter, over seeds.

For the critic's condition layer or the loss weight beta: mean ± std (sample std, n − 1) of
the validation and test metrics per group, the winner chosen on the *validation* mean (the
test split only reports), and, where the trials kept their per-sample test errors, every
pair of groups (the winner's first) with a bootstrap interval over seeds × test samples
(evaluation.significance); every other test metric is compared between the winner and each
other group at the seed level (Welch's t-test). With `report.margins` (seed sets), each
group's seeds' own calibrated margins are set against their ensemble's (`seed_margins`).
Written as `<dir>/<name>.json`, `.md` and `.png`, and logged on the study's parent run.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from defonet import outputs
from defonet.evaluation.ensemble import margins_table
from defonet.evaluation.significance import (
    bootstrap_difference,
    comparison_line,
    paired_t_test,
    seed_level_line,
    welch_test,
)
from defonet.sweeps.spec import CHAIN_GROUP, SweepSpec
from defonet.sweeps.testeval import PER_SAMPLE_KEY
from defonet.tracking import studies as tracking

#: The set-up block's rows: what one training was (`runner.training_setup`), in this order.
SETUP_FIELDS = ("model", "profile", "condition", "loss", "beta", "init_from", "max_epochs",
                "epochs", "steps", "dataset_hash", "cpu", "torch")


@dataclass(frozen=True)
class Training:
    """One trained model of a complete trial: the trial itself, or one link of its chain."""

    number: int
    params: dict
    value: float | None
    user_attrs: dict
    model_dir: Path


def trainings(spec: SweepSpec, trials: Sequence) -> list[Training]:
    """The complete trials' trained models; a chained trial gives one per link, its params
    extended by `chain: <link>` and its metrics read from the link's `<link>:` attributes."""
    out = []
    for trial in sorted(trials, key=lambda t: t.number):
        if not spec.chain:
            out.append(Training(trial.number, dict(trial.params), trial.value,
                                dict(trial.user_attrs), spec.model_dir(trial.number)))
            continue
        for link, _ in spec.chain:
            prefix = f"{link}:"
            attrs = {k[len(prefix):]: v for k, v in trial.user_attrs.items() if k.startswith(prefix)}
            out.append(Training(trial.number, {**trial.params, CHAIN_GROUP: link},
                                attrs.get(spec.metric), attrs, spec.model_dir(trial.number, link)))
    return out


def aggregate_by(trials: Sequence, group_by: str, metrics: Sequence[str],
                 objective_metric: str) -> dict:
    """{group value: {metric: {mean, std, n, values}, "seeds": [...]}} over complete trials."""
    groups: dict[str, dict] = {}
    for trial in sorted(trials, key=lambda t: t.number):
        key = str(trial.params[group_by])
        group = groups.setdefault(key, {"trials": [], "seeds": [], "values": {m: [] for m in metrics}})
        group["trials"].append(trial.number)
        group["seeds"].append(trial.params.get("seed"))
        for metric in metrics:
            value = trial.value if metric == objective_metric else trial.user_attrs.get(metric)
            if value is not None and math.isfinite(float(value)):
                group["values"][metric].append(float(value))
    out = {}
    for key, group in groups.items():
        stats = {}
        for metric, values in group["values"].items():
            if values:
                arr = np.asarray(values)
                std = float(arr.std(ddof=1)) if arr.size > 1 else 0.0
                stats[metric] = {"mean": float(arr.mean()), "std": std, "n": int(arr.size),
                                 "values": values}
        out[key] = {"trials": group["trials"], "seeds": group["seeds"], "metrics": stats}
    return out


def per_sample_errors(trials: Sequence, group_by: str) -> dict[str, np.ndarray]:
    """{group: (seeds, samples) per-sample test errors} of trials that kept them."""
    rows: dict[str, list] = {}
    for trial in sorted(trials, key=lambda t: t.number):
        errors = trial.user_attrs.get(PER_SAMPLE_KEY)
        if errors:
            rows.setdefault(str(trial.params[group_by]), []).append(
                [math.nan if e is None else float(e) for e in errors])
    return {k: np.asarray(v, dtype=float) for k, v in rows.items()
            if len({len(r) for r in v}) == 1}


def pairwise_comparisons(errors: dict[str, np.ndarray], winner: str | None,
                         group_by: str, paired: bool = False) -> list[dict]:
    """Every pair of groups: difference of mean test error (voxels) and its bootstrap interval
    over seeds × samples; the winner's pairs first (the winner as A), then the others in
    order. `paired`: row k of every group is one seed's training (a chain's links)."""
    keys = sorted(errors, key=_sort_key)
    pairs = [(winner, k) for k in keys if winner in errors and k != winner]
    pairs += [(a, b) for i, a in enumerate(keys) for b in keys[i + 1:] if winner not in (a, b)]
    out = []
    for a, b in pairs:
        if errors[a].shape[1] != errors[b].shape[1]:
            continue
        result = bootstrap_difference(errors[a], errors[b],
                                      paired=paired and errors[a].shape == errors[b].shape)
        out.append({"a": a, "b": b, **result,
                    "line": comparison_line(f"{group_by}={a}", f"{group_by}={b}", result)})
    return out


def seed_level_comparisons(groups: dict, winner: str | None, metrics: Sequence[str],
                           group_by: str, paired: bool = False) -> list[dict]:
    """The winner against every other group on each test metric other than the per-sample
    deflection error (which `pairwise_comparisons` covers), over the seeds' values (`paired`:
    one seed's value in each group is a pair, when both groups hold every seed's)."""
    if winner is None:
        return []
    out = []
    for metric in metrics:
        if not metric.startswith("test/") or metric == "test/deflection_error_vox":
            continue
        for other in sorted(groups, key=_sort_key):
            a = groups[winner]["metrics"].get(metric)
            b = groups[other]["metrics"].get(metric)
            if other == winner or a is None or b is None:
                continue
            same_seeds = groups[winner]["seeds"] == groups[other]["seeds"] and len(
                a["values"]) == len(b["values"]) == len(groups[winner]["seeds"])
            result = (paired_t_test(a["values"], b["values"]) if paired and same_seeds
                      else welch_test(a["values"], b["values"]))
            out.append({"metric": metric, "a": winner, "b": other, **result,
                        "line": seed_level_line(metric, f"{group_by}={winner}",
                                                f"{group_by}={other}", result)})
    return out


def seed_margins(spec: SweepSpec, groups: dict, models: Sequence[Training]) -> dict:
    """Per group: its seeds' own margins against their ensemble's (`evaluation.ensemble`), from
    the trials' `generator.pt` on the experiment's dataset; why not, where it cannot be done."""
    from defonet.data.dataset import open_dataset
    from defonet.errors import UserError
    from defonet.evaluation.ensemble import compare_margins
    from defonet.models.checkpoint import load_generator
    from defonet.sweeps.runner import compose_train

    dataset = open_dataset(str(compose_train(spec, []).data.path))
    out = {}
    for key in sorted(groups, key=_sort_key):
        paths = [m.model_dir / "generator.pt" for m in models
                 if str(m.params[spec.report.group_by]) == key]
        try:
            out[key] = compare_margins([load_generator(p) for p in paths], dataset)
        except UserError as exc:  # a seed too few, an uncalibrated or missing checkpoint
            out[key] = {"skipped": str(exc)}
    return out


def _sort_key(value: str):
    try:
        return (0, float(value))
    except ValueError:
        return (1, value)


def pick_winner(groups: dict, metric: str, direction: str) -> str | None:
    scored = {k: g["metrics"][metric]["mean"] for k, g in groups.items() if metric in g["metrics"]}
    if not scored:
        return None
    pick = min if direction == "minimize" else max
    return pick(scored, key=scored.get)


def runner_up_margin(groups: dict, winner: str | None, metric: str, direction: str) -> dict:
    """How far the runner-up trails the winner, and whether that is within one seed std."""
    scored = {k: g["metrics"][metric] for k, g in groups.items() if metric in g["metrics"]}
    if winner is None or len(scored) < 2:
        return {"runner_up": None, "margin_to_runner_up": None, "within_spread": None}
    sign = 1.0 if direction == "minimize" else -1.0
    others = {k: v for k, v in scored.items() if k != winner}
    runner_up = min(others, key=lambda k: sign * others[k]["mean"])
    margin = abs(others[runner_up]["mean"] - scored[winner]["mean"])
    spread = max(scored[winner]["std"], others[runner_up]["std"])
    return {"runner_up": runner_up, "margin_to_runner_up": margin, "within_spread": margin <= spread}


def setup_summary(models: Sequence[Training], trials: Sequence, group_by: str) -> dict:
    """What the sweep trained, read from its trainings' recorded set-ups (`SETUP_FIELDS`, per
    group: the distinct values), the seeds, and its wall time: first trial start to last end,
    and the trials' durations summed (several workers overlap)."""
    per_group: dict[str, dict] = {}
    for model in models:
        setup = model.user_attrs.get("setup") or {}
        group = per_group.setdefault(str(model.params[group_by]), {f: [] for f in SETUP_FIELDS})
        for field_name in SETUP_FIELDS:
            value = setup.get(field_name)
            if value not in group[field_name]:
                group[field_name].append(value)
    starts = [t.datetime_start for t in trials if t.datetime_start is not None]
    ends = [t.datetime_complete for t in trials if t.datetime_complete is not None]
    durations = [(t.datetime_complete - t.datetime_start).total_seconds() for t in trials
                 if t.datetime_start is not None and t.datetime_complete is not None]
    seeds = sorted({m.params.get("seed") for m in models if m.params.get("seed") is not None})
    return {"groups": per_group, "seeds": seeds, "trials": len(trials),
            "wall_s": (max(ends) - min(starts)).total_seconds() if starts and ends else None,
            "trial_s": float(sum(durations)) if durations else None}


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "unknown"
    if seconds < 60:
        return f"{seconds:.0f} s"
    minutes = round(seconds / 60)
    return f"{minutes // 60} h {minutes % 60:02d} min" if minutes >= 60 else f"{minutes} min"


def setup_markdown(setup: dict, group_by: str) -> list[str]:
    """The report's opening block: one row per set-up field, one column per group (a single
    column where every group agrees)."""
    keys = sorted(setup["groups"], key=_sort_key)

    def cell(values: list) -> str:
        shown = [("–" if v is None else f"`{v[:12]}`" if isinstance(v, str) and len(v) == 64
                  else str(v)) for v in values]
        return " / ".join(shown)

    same = all(setup["groups"][k] == setup["groups"][keys[0]] for k in keys) if keys else True
    columns = keys[:1] if same else keys
    header = ["every group"] if same else [f"{group_by} = {k}" for k in keys]
    lines = ["## Set-up", "", "Read from the trainings' own records (composed config, "
             "train_metrics.json, run_identity.json), not typed.", "",
             "| | " + " | ".join(header) + " |", "|---|" + "---|" * len(columns)]
    for field_name in SETUP_FIELDS:
        lines.append(f"| {field_name} | " + " | ".join(
            cell(setup["groups"][k][field_name]) for k in columns) + " |")
    seeds = ", ".join(str(s) for s in setup["seeds"]) or "–"
    lines += ["", f"Seeds: {seeds}; {setup['trials']} trials. Wall time of the sweep: "
              f"{_duration(setup['wall_s'])} from the first trial's start to the last one's end "
              f"({_duration(setup['trial_s'])} of trials summed).", ""]
    return lines


def ablation_markdown(report: dict, history: str = "") -> str:
    metrics = report["metrics"]
    title = ("Seed set: " + " then ".join(report["chain"]) if report.get("chain")
             else f"Ablation: {report['group_by']}")
    lines = [f"# {title} ({report['study_name']})", ""]
    if report.get("setup"):
        lines += setup_markdown(report["setup"], report["group_by"])
    lines += ["## Results", "",
              f"Mean ± std over seeds (sample std); winner chosen on `{report['objective']}` "
              f"({report['direction']}).", ""]
    lines.append("| " + " | ".join([report["group_by"], "seeds"] + metrics) + " |")
    lines.append("|" + "---|" * (len(metrics) + 2))
    for key in sorted(report["groups"], key=_sort_key):
        group = report["groups"][key]
        cells = [key + (" **(winner)**" if key == report["winner"] else ""), str(len(group["trials"]))]
        for metric in metrics:
            stat = group["metrics"].get(metric)
            cells.append("–" if stat is None else f"{stat['mean']:.4g} ± {stat['std']:.2g}")
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    if report["winner"] is not None:
        win = report["groups"][report["winner"]]["metrics"][report["objective"]]
        lines.append(f"Winner: {report['group_by']} = {report['winner']} with "
                     f"{report['objective']} = {win['mean']:.4g} ± {win['std']:.2g} "
                     f"over {win['n']} seeds.")
        margin = report.get("margin_to_runner_up")
        if margin is not None:
            verdict = ("within the seeds' spread: not a significant win" if report["within_spread"]
                       else "larger than the seeds' spread")
            lines.append(f"Margin to the runner-up ({report['runner_up']}): {margin:.3g}, {verdict}.")
        comparisons = report.get("comparisons") or []
        if comparisons:
            lines += ["", "On the test split (per-sample max-deflection errors, every pair of "
                      "groups, the winner's first):", ""]
            lines += [f"- {c['line']}." for c in comparisons]
        seed_level = report.get("seed_level_comparisons") or []
        if seed_level:
            seeds = min(c["seeds_a"] for c in seed_level)
            test = ("a paired t-test over seeds" if all(c.get("paired") for c in seed_level)
                    else "Welch's t-test")
            lines += ["", "Other test metrics, the winner against each group over the seeds' "
                      f"values ({test}; with {seeds} seeds a side it has little power):", ""]
            lines += [f"- {c['line']}." for c in seed_level]
    else:
        lines.append("No complete trial yet: no winner.")
    for key, result in (report.get("margins") or {}).items():
        lines += ["", f"## Margins: {report['group_by']} = {key}, each seed's own against the "
                  "seeds' ensemble", ""]
        lines += ([f"Not compared: {result['skipped']}."] if "skipped" in result
                  else margins_table(result))
    if history.strip():
        lines += ["", history.strip()]
    return "\n".join(lines) + "\n"


def ablation_chart(report: dict, path: Path) -> None:
    """Bar chart: one panel per metric, mean with ±std error bars per group."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = [m for m in report["metrics"]
               if any(m in g["metrics"] for g in report["groups"].values())]
    keys = sorted(report["groups"], key=_sort_key)
    fig, axes = plt.subplots(1, max(1, len(metrics)), figsize=(4 * max(1, len(metrics)), 3.2),
                             squeeze=False)
    for axis, metric in zip(axes[0], metrics):
        means = [report["groups"][k]["metrics"].get(metric, {}).get("mean", np.nan) for k in keys]
        stds = [report["groups"][k]["metrics"].get(metric, {}).get("std", 0.0) for k in keys]
        colours = ["tab:orange" if k == report["winner"] else "tab:blue" for k in keys]
        axis.bar(keys, means, yerr=stds, capsize=4, color=colours)
        axis.set_xlabel(report["group_by"])
        axis.set_title(metric, fontsize=9)
    fig.tight_layout()
    try:
        with outputs.atomic_path(path) as tmp:
            fig.savefig(tmp, format="png", dpi=100)
    finally:
        plt.close(fig)


def write_ablation_report(spec: SweepSpec, complete_trials: Sequence, client, parent_id: str) -> dict:
    """Aggregate, write json/md/png under `spec.report.dir`, log them and the means on the parent."""
    assert spec.report is not None
    metrics = list(dict.fromkeys([spec.metric, *spec.report.metrics]))
    models = trainings(spec, complete_trials)
    groups = aggregate_by(models, spec.report.group_by, metrics, spec.metric)
    # a chain's links are paired by seed: link k of a trial was trained from link k - 1
    paired = bool(spec.chain) and spec.report.group_by == CHAIN_GROUP
    report = {
        "study_name": spec.study_name, "group_by": spec.report.group_by,
        "objective": spec.metric, "direction": spec.direction, "metrics": metrics,
        "n_complete": len(complete_trials), "groups": groups,
        "winner": pick_winner(groups, spec.metric, spec.direction),
        "setup": setup_summary(models, complete_trials, spec.report.group_by),
        "chain": [link for link, _ in spec.chain],
    }
    report.update(runner_up_margin(groups, report["winner"], spec.metric, spec.direction))
    report["comparisons"] = pairwise_comparisons(
        per_sample_errors(models, spec.report.group_by), report["winner"],
        spec.report.group_by, paired=paired)
    report["seed_level_comparisons"] = seed_level_comparisons(
        groups, report["winner"], metrics, spec.report.group_by, paired=paired)
    if spec.report.margins:
        report["margins"] = seed_margins(spec, groups, models)
    folder = Path(spec.report.dir)
    folder.mkdir(parents=True, exist_ok=True)
    json_path = folder / f"{spec.report.name}.json"
    md_path = folder / f"{spec.report.name}.md"
    png_path = folder / f"{spec.report.name}.png"
    outputs.write_text_atomic(json_path, json.dumps(report, indent=1, sort_keys=True) + "\n")
    history = "" if spec.report.history is None else Path(spec.report.history).read_text()
    outputs.write_text_atomic(md_path, ablation_markdown(report, history))
    ablation_chart(report, png_path)
    for path in (json_path, md_path, png_path):
        tracking.log_file_artifact(client, parent_id, path)
    for key, group in groups.items():
        for metric, stat in group["metrics"].items():
            safe = metric.replace("/", "_")
            prefix = f"ablation/{tracking.key_part(key)}/{tracking.key_part(safe)}"
            client.log_metric(parent_id, f"{prefix}_mean", stat["mean"])
            client.log_metric(parent_id, f"{prefix}_std", stat["std"])
    if report["winner"] is not None:
        client.set_tag(parent_id, f"ablation.winner.{tracking.key_part(spec.report.group_by)}",
                       report["winner"])
    report["paths"] = {"json": str(json_path), "md": str(md_path), "png": str(png_path)}
    return report
