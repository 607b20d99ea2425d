# No tracking (quick local checks).
enabled: false
tracking_uri: null
artifact_location: null
experiment_name: null
run_name: null
register_model: false
