# optimizer=preset (the default): every optimizer.* value is the scenario preset's (fpirhc.runs.scenarios.SCENARIOS).
# Override single keys on the command line, e.g. optimizer.iterations=1,21,100
# The keys and their types are the fields of fpirhc.runs.config.OptimizerConfig.
