"""Join every reports/eval/*/metrics.json into reports/summary.md: `python src/report.py`."""

from __future__ import annotations

import argparse

from defonet.errors import run_guarded


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="report", description=__doc__)
    parser.add_argument("--eval-root", default="reports/eval", help="folder of evaluations")
    parser.add_argument("--out", default="reports/summary.md", help="markdown file to write")
    parser.add_argument("--profile", default=None, help="profile name to state (cpu, gpu)")
    args = parser.parse_args(argv)
    from defonet.evaluation import write_summary

    print(f"wrote {write_summary(args.eval_root, args.out, args.profile)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_guarded(main, program="report"))
