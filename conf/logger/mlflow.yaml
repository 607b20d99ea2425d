# MLflow: embedded sqlite store + artifact folder, both overridable by env var or here.
enabled: true
tracking_uri: ${oc.env:MLFLOW_TRACKING_URI,sqlite:///mlflow.db}
# Where a new experiment keeps its artifacts; null leaves it to the store: with a tracking
# server, its own artifact root, served to every client (a local folder is this machine's).
artifact_location: ${oc.env:MLFLOW_ARTIFACT_ROOT,mlartifacts}
experiment_name: defonet-${scenario}
run_name: ${experiment_name}
# Log the exported generator.pt as an MLflow model (pyfunc, with its signature) and register it
# as a new version of `defonet-<scenario>`; the alias `best` follows the best validation value.
register_model: true
# Whether this training may take the `best` alias (when it beats the holder): the pipeline's
# trainings pass true (dvc.yaml), so `models:/defonet-<name>@best` is a model DVC tracks; a hand
# run registers its version beside them and leaves the alias, unless asked with true here.
move_best_alias: false
# A tracking server over HTTP (tracking_uri: http://host:5000). A request that finds it down is
# tried again http_max_retries times, after waits of 0, 2, 4, 8 … × http_backoff_factor_s seconds
# (+ up to 1 s jitter each), every try given http_timeout_s to answer: 5 / 2 / 30 ride out a
# minute of outage (a server restart), during which a log call waits and the training pauses;
# past that the command fails in one line naming the server. A training sets MLflow's
# MLFLOW_HTTP_REQUEST_{MAX_RETRIES,BACKOFF_FACTOR,TIMEOUT} from these (MLflow's own defaults,
# 7 / 2 / 120, wait ~4 min per request). Whole numbers: MLflow reads them as integers.
http_max_retries: 5
http_backoff_factor_s: 2
http_timeout_s: 30
