"""Convert the authors' TFRecords or a COMSOL grid export into a defonet dataset folder at
<out>.

    python src/import_dataset.py source=tfrecord path=data/raw/3d-physnet out=data/datasets/physnet
    python src/import_dataset.py source=comsol path=export.txt source.conditions=sweep.csv source.undeformed_column=0 out=data/comsol
"""

from __future__ import annotations

from defonet.entry import EntryPoint

ENTRY = EntryPoint("import_dataset", __doc__, output_keys=("out",))


def import_one(cfg) -> dict:
    from defonet.data.importers import import_dataset

    summary = import_dataset(cfg)
    splits = ", ".join(f"{k} {v}" for k, v in sorted(summary["splits"].items()))
    print(f"imported {summary['samples']} samples ({splits}) into {summary['out']} "
          f"in {summary['seconds']:.1f} s")
    return summary


main = ENTRY.main(import_one)

if __name__ == "__main__":
    ENTRY.run(main)
