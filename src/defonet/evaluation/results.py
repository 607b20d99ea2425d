"""The headline results table: the paper's numbers beside ours, per scenario, for the README.

The report stage reduces every `reports/eval/*/metrics.json` to `reports/results.json` (a few
rows a reader compares with the paper; the full tables stay in `reports/summary.md`) and
writes its markdown into README.md between the results markers. The JSON is committed with the
README, so a fresh checkout, which has no `reports/eval/` until `make repro`, still shows the
table and the test can check that the README's copy is the one the JSON renders.
"""

from __future__ import annotations

import json
from pathlib import Path

from defonet import outputs
from defonet.errors import DataError
from defonet.evaluation import scenarios
from defonet.evaluation.markdown import _fmt, _paper_order, named_planks_error_vox

#: The lines that fence the generated table in README.md (the start line also says so).
START_MARKER = "<!-- results:start: written by the report stage from reports/results.json -->"
END_MARKER = "<!-- results:end -->"

#: Which methods the table shows, as column keys of each row, and their headings.
COLUMNS = {"paper": "paper", "gan": "IcGAN", "autoencoder": "autoencoder alone"}


def _row(scenario: str, measure: str, digits: int, paper, gan, autoencoder) -> dict:
    return {"scenario": scenario, "measure": measure, "digits": digits,
            "paper": paper, "gan": gan, "autoencoder": autoencoder}


def _bridge_rows(table: dict) -> list[dict]:
    cases: dict[tuple, dict] = {}
    for cell in table.get("cells", {}).values():
        cases.setdefault((cell["material"], cell["payload_kg"]), {})[cell["position_m"]] = cell
    rows = []
    for (material, payload), by_position in sorted(cases.items(), key=_paper_order):
        positions = sorted(by_position)
        label = (f"{scenarios.MATERIAL_LABELS.get(material, material).lower()}, "
                 f"{'5 kg payload' if payload else 'no payload'}")
        where = " / ".join(f"{round(p * 100)}" for p in positions)
        per_method = {m: [by_position[p].get("rmse_cm", {}).get(m) for p in positions]
                      for m in ("gan", "autoencoder")}
        rows.append(_row("bridge (§IV-A)", f"Table I RMSE (cm) at {where} cm: {label}", 2,
                         [by_position[p].get("paper_rmse_cm") for p in positions],
                         per_method["gan"], per_method["autoencoder"]))
    verdicts = list(table.get("verdicts", {}).values())
    correct = table.get("verdicts_correct", {})
    if verdicts:
        paper_right = sum(v.get("paper_safe") == v.get("fem_safe") for v in verdicts
                          if v.get("paper_safe") is not None and v.get("fem_safe") is not None)
        rows.append(_row("bridge (§IV-A)", "safety verdicts matching the FEM, paper cases "
                         "(every draw right; draws right)", 0,
                         f"{paper_right}/{len(verdicts)}",
                         *(f"{correct[m]['correct']}/{correct[m]['cases']}"
                           + _draws_right([v.get("agreement", {}).get(m) for v in verdicts])
                           if m in correct else None for m in ("gan", "autoencoder"))))
    return rows


def _draws_right(agreements: list) -> str:
    """'; 19/20 draws' summed over cases or cells; '' for tables without draws."""
    judged = [a for a in agreements if a and a.get("n")]
    if not judged:
        return ""
    return (f"; {sum(a['agree'] for a in judged)}/{sum(a['n'] for a in judged)} draws")


def _foam_rows(table: dict) -> list[dict]:
    rows = []
    cells = list(table.get("cells", {}).values())
    if cells:
        def right(method):
            judged = [c for c in cells if c["predicted_obstacle"].get(method) is not None]
            return (f"{sum(c['predicted_obstacle'][method] == c['fem_obstacle'] for c in judged)}"
                    f"/{len(judged)}"
                    + _draws_right([c.get("agreement", {}).get(method) for c in judged])
                    ) if judged else None
        rows.append(_row("foam (§IV-B)", "obstacle verdicts matching the FEM, wheel × payload "
                         "(mean sink; draws right)", 0, None, right("gan"), right("autoencoder")))
    for name, route in table.get("routes", {}).items():
        payload = name.removeprefix("payload").replace("kg", " kg")  # payload5kg → 5 kg
        fem = str(route["fem"]).replace("_", " ")
        rows.append(_row("foam (§IV-B)", f"route with {payload} payload (FEM: {fem})", 0,
                         route.get("paper"), route.get("gan"), route.get("autoencoder")))
    return rows


def _generalisation_rows(table: dict) -> list[dict]:
    return [_row("generalisation (§IV-C)",
                 f"max-deflection error (voxels) at the unseen {entry['length_m']:.1f} m", 2,
                 entry.get("paper_error_vox"), entry.get("error_vox", {}).get("gan"),
                 entry.get("error_vox", {}).get("autoencoder"))
            for entry in sorted(table.values(), key=lambda e: e["length_m"])]


def _planks_rows(table: dict) -> list[dict]:
    """Beyond the paper: the held-out planks' error and verdicts (no paper numbers)."""
    rows = []
    for entry in table.get("held_out", {}).values():
        label = entry["label"]
        rows.append(_row("planks (beyond the paper)",
                         f"max-deflection error (voxels), {label} planks (n={entry['n']})", 2,
                         None, entry["error_vox"].get("gan"),
                         entry["error_vox"].get("autoencoder")))

        def right(method, entry=entry):
            verdicts = entry["verdicts"].get(method)
            return f"{verdicts['correct']}/{verdicts['cases']}" if verdicts else None
        rows.append(_row("planks (beyond the paper)",
                         f"safety verdicts matching the FEM, {label} planks", 0, None,
                         right("gan"), right("autoencoder")))
    return rows


def _named_planks_rows(experiments: dict[str, dict]) -> list[dict]:
    """The paper's two planks through the planks model, beside the bridge model's IcGAN."""
    gan, bridge = named_planks_error_vox(experiments, "gan")
    autoencoder, _ = named_planks_error_vox(experiments, "autoencoder")
    if gan is None and autoencoder is None:
        return []
    beside = "" if bridge is None else f"; bridge model {_fmt(bridge, 3)}"
    return [_row("planks (beyond the paper)", "the paper's two planks: Table I RMSE (voxels), "
                 f"mean of the cells{beside}", 3, None, gan, autoencoder)]


def results_digest(experiments: dict[str, dict], environment: dict | None,
                   profile: str | None, code: str | None) -> dict:
    """The README's rows from every experiment's metrics.json, with the CPU and the code that
    made them (`code`: the commit the report stage ran at)."""
    environment = environment or {}
    rows: list[dict] = []
    for data in experiments.values():
        tables = data.get("scenario_tables", {})
        if "table_i" in tables:
            rows += _bridge_rows(tables["table_i"])
        if "foam" in tables:
            rows += _foam_rows(tables["foam"])
        if "generalisation" in tables:
            rows += _generalisation_rows(tables["generalisation"])
        if "planks" in tables:
            rows += _planks_rows(tables["planks"])
    rows += _named_planks_rows(experiments)
    profiles = sorted({str(m.get("profile")) for m in experiments.values()})
    return {"source": "the report stage, from `reports/eval/*/metrics.json`", "code": code,
            "profile": profile or ", ".join(profiles) or None,
            "cpu": environment.get("cpu") or (
                f"{environment['cpu_count']} CPUs" if environment.get("cpu_count") else None),
            "gpu": environment.get("cuda"), "torch": environment.get("torch"),
            "test_samples": {name: m.get("n_samples") for name, m in experiments.items()},
            "rows": rows}


def _cell(value, digits: int | None) -> str:
    """A number with `digits` decimals (None: as the paper prints it), a list of them joined
    by slashes, or a word (hard_floor → hard floor)."""
    if isinstance(value, list):
        return " / ".join(_cell(v, digits) for v in value)
    if isinstance(value, str):
        return value.replace("_", " ")
    if isinstance(value, (int, float)) and not isinstance(value, bool) and (
            digits is None or isinstance(value, int)):
        return f"{value:g}"
    return _fmt(value, digits)


def results_markdown(digest: dict) -> str:
    """The block between the README's markers: one line naming CPU and code, then the table."""
    if not digest.get("rows"):
        return ("No evaluated experiments yet: `make repro` runs them and writes this table.\n")
    samples = ", ".join(f"{n} {name}" for name, n in digest.get("test_samples", {}).items())
    lines = [
        f"Test split ({samples} samples), one seed per model, profile `{digest.get('profile')}`, "
        f"on {digest.get('cpu') or 'an unrecorded CPU'}"
        f"{'' if not digest.get('gpu') else ' with ' + digest['gpu']}"
        f", torch {digest.get('torch')}. Source: {digest.get('source')}"
        f"{', code at commit ' + digest['code'] if digest.get('code') else ''}.", "",
        "| scenario | measure | " + " | ".join(COLUMNS.values()) + " |",
        "|---|---|" + "---|" * len(COLUMNS)]
    for row in digest["rows"]:
        lines.append(f"| {row['scenario']} | {row['measure']} | " + " | ".join(
            _cell(row.get(key), None if key == "paper" else row.get("digits", 2))
            for key in COLUMNS) + " |")
    return "\n".join(lines) + "\n"


def replace_block(text: str, block: str, where: str = "README.md", markers: tuple[str, str] = (
        START_MARKER, END_MARKER), name: str = "results") -> str:
    """`text` with everything between the `markers` (the results block's by default) replaced
    by `block`."""
    start_marker, end_marker = markers
    start, end = text.find(start_marker), text.find(end_marker)
    if start < 0 or end < start:
        raise DataError(f"{where} has no {name} block: put the lines {start_marker} and "
                        f"{end_marker} where the table goes")
    head = text[:start + len(start_marker)]
    return f"{head}\n{block}{text[end:]}"


def write_results(digest: dict, json_path: str | Path, readme: str | Path | None = None) -> Path:
    """Write `reports/results.json` and, given a README, its generated block (atomic writes)."""
    json_path = Path(json_path)
    text = None
    if readme is not None:  # checked first: a README without its block writes nothing
        readme = Path(readme)
        if not readme.is_file():
            raise DataError(f"README to update not found: {readme}")
        text = replace_block(readme.read_text(encoding="utf-8"), results_markdown(digest),
                             str(readme))
    outputs.write_bytes_atomic(json_path, (json.dumps(digest, indent=1, ensure_ascii=False,
                                                      allow_nan=False) + "\n").encode())
    if text is not None:
        outputs.write_bytes_atomic(readme, text.encode("utf-8"))
    return json_path


def read_results(json_path: str | Path) -> dict:
    try:
        return json.loads(Path(json_path).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise DataError(f"cannot read the results digest {json_path}: {exc}") from None
