# Knowledge distillation: the generator being trained (the student, e.g. a narrower
# `model.generator.channels`) also learns a trained generator's TSDF on every training input:
#   python src/train.py +experiment=bridge +distill=student distill.teacher=models/bridge/generator.pt
# Not in the defaults: a training without `+distill=...` is unchanged (docs/architecture.md).
# The teacher must predict a TSDF on the same grid and encode the conditions as this training
# does (same dataset and `condition`); it is frozen and not saved with the student.
teacher: ???
# Weight of the student-teacher TSDF L1 (band-weighted like loss.tsdf_band_weight) added to
# the autoencoder term, beside the ground truth's.
weight: 1.0
