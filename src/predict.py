"""Thin entry point: `python src/predict.py ARGS` is `defonet predict ARGS`."""

from __future__ import annotations

import sys

from defonet.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["predict", *sys.argv[1:]]))
