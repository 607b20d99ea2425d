# IcGAN against the autoencoder alone over seeds: beta 0.95 (the default IcGAN) and 1.0 (no
# critic) × 3 seeds on one experiment, at equal epochs, one MLflow parent run for the set.
# The report (reports/seeds_<experiment>.{json,md,png}) gives mean ± std over seeds and the
# bootstrap interval over seeds × test samples of the difference, and how each seed's
# calibrated 90 % interval covers the test split:
#   python src/sweep.py sweep=seeds sweep.experiment=generalisation
# (`dvc repro sweeps/dvc.yaml` runs it for bridge and generalisation, and sweep=seeds_foam.)
defaults:
  - beta_ablation
  - _self_

name: seeds
experiment: bridge
params:
  beta:
    choices: [0.95, 1.0]
report:
  name: seeds_${..experiment}
  metrics: [val/deflection_error_vox, val/iou, test/deflection_error_vox, test/iou,
            test/unseen_iou, test/surface_ratio, test/coverage, test/interval_width_cm]
  margins: true                       # each method's 3 seeds against their ensemble (docs/calibration.md)
