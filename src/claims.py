"""The paper's claims beside what the sweeps measured: `python src/claims.py` reads the sweep
reports under reports/ and writes reports/claims.json (with `--readme README.md`, also the
README's claims table)."""

from __future__ import annotations

import argparse

from defonet.errors import run_guarded


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="claims", description=__doc__)
    parser.add_argument("--reports", default="reports", help="folder of the sweep reports")
    parser.add_argument("--out", default="reports/claims.json", help="digest to write")
    parser.add_argument("--readme", default=None, help="rewrite this README's claims block")
    args = parser.parse_args(argv)
    from defonet.sweeps.claims import write_claims

    digest = write_claims(args.reports, args.out, args.readme)
    print(f"wrote {args.out} ({len(digest['claims'])} claims)"
          + (f" and the claims block of {args.readme}" if args.readme else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(run_guarded(main, program="claims"))
