# MLflow: embedded sqlite store + artifact folder, both overridable by env var or here.
enabled: true
tracking_uri: ${oc.env:MLFLOW_TRACKING_URI,sqlite:///mlflow.db}
artifact_location: ${oc.env:MLFLOW_ARTIFACT_ROOT,mlartifacts}
experiment_name: defonet-${scenario}
run_name: ${experiment_name}
