# No tracking (quick local checks).
enabled: false
tracking_uri: null
artifact_location: null
experiment_name: null
run_name: null
register_model: false
move_best_alias: false
http_max_retries: null
http_backoff_factor_s: null
http_timeout_s: null
