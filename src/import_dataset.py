"""Import data made elsewhere into a defonet dataset.

    python src/import_dataset.py source=tfrecord path=data/raw/3d-physnet out=data/datasets/physnet
    python src/import_dataset.py source=comsol path=export.txt source.conditions=sweep.csv \
        source.undeformed_column=0 out=data/comsol
"""

from __future__ import annotations

import sys

from defonet.config import compose
from defonet.data.importers import import_dataset
from defonet.errors import run_guarded


def main(argv: list[str] | None = None) -> dict:
    cfg = compose("import_dataset", sys.argv[1:] if argv is None else argv)
    summary = import_dataset(cfg)
    splits = ", ".join(f"{k} {v}" for k, v in sorted(summary["splits"].items()))
    print(
        f"imported {summary['samples']} samples ({splits}) into {summary['out']} "
        f"in {summary['seconds']:.1f} s"
    )
    return summary


if __name__ == "__main__":
    run_guarded(main, program="import_dataset")
