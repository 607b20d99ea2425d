"""Run every benchmark in turn (`make bench`); each prints its table and writes its report.

Benchmarks are never timed tests: shared machines make timings flaky, so figures go into
reports/ from a run on a quiet machine, and docs/benchmarks.md is regenerated from them last.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
BENCHMARKS = ("bench_fem.py", "bench_model.py", "bench_predict.py", "bench_scale.py",
              "bench_train.py")


def main() -> int:
    failed = []
    for name in BENCHMARKS:
        print(f"== {name}", flush=True)
        if subprocess.run([sys.executable, str(HERE / name)]).returncode != 0:
            failed.append(name)
    # The page is rendered from whatever JSON the runs left, a failed one's previous JSON too.
    print("== docs_page.py", flush=True)
    if subprocess.run([sys.executable, str(HERE / "docs_page.py")]).returncode != 0:
        failed.append("docs_page.py")
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
