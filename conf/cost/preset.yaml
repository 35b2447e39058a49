# cost=preset (the default): every cost.* value is the scenario preset's (fpirhc.runs.scenarios.SCENARIOS).
# Override single keys on the command line, e.g. cost.alpha_c=6,8
# The keys and their types are the fields of fpirhc.runs.config.CostConfig.
