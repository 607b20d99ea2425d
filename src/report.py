"""Join every reports/eval/*/metrics.json into reports/summary.md: `python src/report.py`
(with `--results reports/results.json --readme README.md`, also the README's results table)."""

from __future__ import annotations

import argparse

from defonet.errors import run_guarded


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="report", description=__doc__)
    parser.add_argument("--eval-root", default="reports/eval", help="folder of evaluations")
    parser.add_argument("--out", default="reports/summary.md", help="markdown file to write")
    parser.add_argument("--profile", default=None, help="profile name to state (cpu, gpu)")
    parser.add_argument("--results", default=None,
                        help="also write the headline digest here (reports/results.json)")
    parser.add_argument("--readme", default=None,
                        help="with --results: rewrite this README's results block from it")
    args = parser.parse_args(argv)
    from defonet.evaluation import write_summary

    out = write_summary(args.eval_root, args.out, args.profile, args.results, args.readme)
    print(f"wrote {out}" + (f", {args.results}" if args.results else "")
          + (f" and the results block of {args.readme}" if args.readme else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(run_guarded(main, program="report"))
