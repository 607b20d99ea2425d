# MLflow: embedded sqlite store + artifact folder, both overridable by env var or here.
enabled: true
tracking_uri: ${oc.env:MLFLOW_TRACKING_URI,sqlite:///mlflow.db}
artifact_location: ${oc.env:MLFLOW_ARTIFACT_ROOT,mlartifacts}
experiment_name: defonet-${scenario}
run_name: ${experiment_name}
# Log the exported generator.pt as an MLflow model (pyfunc, with its signature) and register it
# as a new version of `defonet-<scenario>`; the alias `best` follows the best validation value.
register_model: true
