# tracking=preset (the default): every tracking.* value is the scenario preset's (fpirhc.runs.scenarios.SCENARIOS).
# Override single keys on the command line, e.g. tracking.adaptive=false
# The keys and their types are the fields of fpirhc.runs.config.TrackingConfig.
