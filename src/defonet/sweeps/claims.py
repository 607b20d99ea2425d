"""The paper's claims beside what the sweeps measured, for the README.

Each claim names the sweep report that tests it, the group the paper favours and the groups it
is set against. The finding is read from that report's comparisons on the test split (the
per-sample max-deflection error, a bootstrap interval over seeds × samples,
`evaluation.significance`): "supported" when the paper's group has the lower error against every
other group and significantly so, "contradicted" when another group is significantly better,
"no significant difference" otherwise. `reports/claims.json` keeps the digest and the README's
claims block is rendered from it, so the two cannot drift apart.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from defonet import outputs
from defonet.errors import DataError
from defonet.evaluation.results import replace_block

#: The lines that fence the generated claims table in README.md.
START_MARKER = "<!-- claims:start: written by `python src/claims.py` from reports/claims.json -->"
END_MARKER = "<!-- claims:end -->"

SUPPORTED = "supported"
CONTRADICTED = "contradicted"
UNDECIDED = "no significant difference"


@dataclass(frozen=True)
class Claim:
    report: str  # the sweep report's name (reports/<report>.json)
    claim: str
    favoured: str  # the group the paper favours, as the report names it
    label: str  # how the README names the favoured group against the others
    #: the groups the claim sets the favoured one against (empty: every other group)
    against: tuple[str, ...] = ()


PAPER_CLAIMS = (
    Claim("seeds_bridge", "the IcGAN predicts the bridge better than the autoencoder alone",
          "icgan", "IcGAN vs autoencoder, 5 seeds"),
    Claim("seeds_foam", "the IcGAN predicts the foam better than the autoencoder alone",
          "icgan", "IcGAN vs autoencoder, 5 seeds"),
    Claim("seeds_generalisation", "the IcGAN generalises to unseen lengths better than the "
          "autoencoder alone", "icgan", "IcGAN vs autoencoder, 5 seeds"),
    Claim("ablation_beta", "the adversarial term helps (β = 0.95 against β = 1, no critic)",
          "0.95", "β ∈ {0.9, 0.95, 0.99, 1}, equal steps, 3 seeds", against=("1.0",)),
    Claim("ablation_condition_layer", "the critic takes the condition best at its second layer",
          "1", "layers 0–4, 3 seeds"),
)


#: The per-measure table of the seed sets: (metric, heading, higher is better). The error is
#: compared per sample (bootstrap), the others over the seeds' values (Welch's test).
MEASURES = (
    ("test/deflection_error_vox", "max-deflection error", False),
    ("test/iou", "IoU", True),
    ("test/unseen_iou", "unseen IoU", True),
    ("test/surface_ratio", "surface ratio", None),  # 1 is right: nearer 1 is better
    ("test/chamfer_vox", "Chamfer", False),
    ("test/verdict_accuracy", "verdicts right", True),
    ("test/interval_width_cm", "interval width", False),
)


def measure_winners(claim: Claim, report: dict, against: list[dict]) -> dict:
    """{metric: the significantly better group, or None (no significant difference)} of a
    two-group report; the surface ratio is judged by its distance from 1."""
    out = {}
    groups = report.get("groups") or {}
    for metric, _, higher in MEASURES:
        if metric == "test/deflection_error_vox":
            if against:
                a = against[0]
                out[metric] = (None if not a["significant"] else claim.favoured
                               if a["difference"] < 0 else a["other"])
            continue
        found = [c for c in report.get("seed_level_comparisons") or [] if c["metric"] == metric]
        if not found:
            continue
        c = found[0]
        if not c["significant"]:
            out[metric] = None
            continue
        if higher is None:
            means = {k: groups.get(k, {}).get("metrics", {}).get(metric, {}).get("mean")
                     for k in (c["a"], c["b"])}
            if None in means.values():
                continue
            out[metric] = min(means, key=lambda k: abs(means[k] - 1.0))
            continue
        out[metric] = c["a"] if (c["difference"] > 0) == higher else c["b"]
    return out


def finding(claim: Claim, report: dict) -> dict:
    """What the report says about the claim: the favoured group's test-error difference
    against each other group (favoured − other, voxels; negative = the paper's group is
    better), its interval and significance, and the verdict."""
    against = []
    for comparison in report.get("comparisons") or []:
        pair = (comparison["a"], comparison["b"])
        if claim.favoured not in pair:
            continue
        sign = 1.0 if pair[0] == claim.favoured else -1.0
        if claim.against and (pair[1] if sign > 0 else pair[0]) not in claim.against:
            continue
        low, high = sorted((sign * comparison["low"], sign * comparison["high"]))
        against.append({"other": pair[1] if sign > 0 else pair[0],
                        "difference": sign * comparison["difference"], "low": low, "high": high,
                        "significant": bool(comparison["significant"])})
    if not against:
        verdict = None
    elif any(a["significant"] and a["difference"] > 0 for a in against):
        verdict = CONTRADICTED
    elif all(a["significant"] and a["difference"] < 0 for a in against):
        verdict = SUPPORTED
    else:
        verdict = UNDECIDED
    setup = report.get("setup") or {}
    two_groups = len(report.get("groups") or {}) == 2
    return {"report": claim.report, "claim": claim.claim, "favoured": claim.favoured,
            "label": claim.label, "validation_winner": report.get("winner"),
            "seeds": len(setup.get("seeds") or []), "against": against, "verdict": verdict,
            "measures": measure_winners(claim, report, against) if two_groups else {}}


def claims_digest(reports_dir: str | Path) -> dict:
    """Every claim whose report exists under `reports_dir`, in the order of `PAPER_CLAIMS`."""
    folder = Path(reports_dir)
    rows = []
    for claim in PAPER_CLAIMS:
        path = folder / f"{claim.report}.json"
        if not path.is_file():
            continue
        try:
            report = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise DataError(f"cannot read the sweep report {path}: {exc}") from None
        rows.append(finding(claim, report))
    return {"claims": rows}


def claims_markdown(digest: dict) -> str:
    """The README's block: one row per claim, the paper's side and ours."""
    if not digest.get("claims"):
        return "No sweep report yet: `dvc repro sweeps/dvc.yaml` measures the claims.\n"
    lines = ["| the paper's claim | our test | test error, paper's choice − other (voxel, 95 % "
             "interval) | we find |", "|---|---|---|---|"]
    for row in digest["claims"]:
        differences = "; ".join(
            f"vs {a['other']}: {a['difference']:+.3f} [{a['low']:+.3f}, {a['high']:+.3f}]"
            for a in row["against"]) or "–"
        verdict = row["verdict"] or "not compared"
        lines.append(f"| {row['claim']} | [{row['label']}](reports/{row['report']}.md) | "
                     f"{differences} | {verdict} |")
    per_measure = [row for row in digest["claims"] if row.get("measures")]
    if per_measure:
        shown = [(m, heading) for m, heading, _ in MEASURES
                 if any(m in row["measures"] for row in per_measure)]
        lines += ["", "Per measure, the significantly better one (n.s.: no significant "
                  "difference at 95 %):", "",
                  "| report | " + " | ".join(h for _, h in shown) + " |",
                  "|---|" + "---|" * len(shown)]
        for row in per_measure:
            cells = [("–" if m not in row["measures"] else row["measures"][m] or "n.s.")
                     for m, _ in shown]
            lines.append(f"| {row['report']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_claims(reports_dir: str | Path, json_path: str | Path,
                 readme: str | Path | None = None) -> dict:
    """Write the digest and, given a README, its claims block (atomic writes; a README
    without the block writes nothing)."""
    digest = claims_digest(reports_dir)
    text = None
    if readme is not None:
        readme = Path(readme)
        if not readme.is_file():
            raise DataError(f"README to update not found: {readme}")
        text = replace_block(readme.read_text(encoding="utf-8"), claims_markdown(digest),
                             str(readme), (START_MARKER, END_MARKER), "claims")
    outputs.write_text_atomic(json_path, json.dumps(digest, indent=1, ensure_ascii=False) + "\n")
    if text is not None:
        outputs.write_text_atomic(readme, text)
    return digest
