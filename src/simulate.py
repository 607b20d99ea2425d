"""Run the FEM over a scenario's sampled scenes and write a dataset folder (manifest.json +
shards) to <out>.

    python src/simulate.py dataset=bridge n_jobs=2
    python src/simulate.py dataset=foam n_samples=20 out=data/datasets/foam_small
    python src/simulate.py -m dataset=bridge seed=0,1 n_samples=10

Thin entry point: Hydra's standard flags and composition of conf/simulate.yaml
(`defonet.entry`), then `defonet.data.simulate.simulate_from_config` per run.
"""

from __future__ import annotations

import logging

from defonet.entry import EntryPoint

ENTRY = EntryPoint("simulate", __doc__, output_keys=("out",))


def simulate_one(cfg) -> str:
    from defonet.data.simulate import simulate_from_config

    path = simulate_from_config(cfg)
    print(f"dataset written: {path}")
    return str(path)


main = ENTRY.main(simulate_one)

if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    logging.getLogger("skfem").setLevel(logging.WARNING)  # per-assembly chatter
    ENTRY.run(main)
