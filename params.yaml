# The pipeline's dial board: DVC tracks these values and passes them to the Hydra entry scripts.
profile: cpu
