"""defonet: learn how bodies deform under load (Defo-Net), from an open FEM data engine to a
robot-facing predictor."""

__version__ = "0.1.0"

import os as _os

# No usage data leaves the machine by default: MLflow's telemetry is off unless the user turns
# it back on (MLFLOW_DISABLE_TELEMETRY=false). Set before anything imports mlflow.
_os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
