# plant=preset (the default): every plant.* value is the scenario preset's (fpirhc.runs.scenarios.SCENARIOS).
# Override single keys on the command line, e.g. plant.k12=0
# The keys and their types are the fields of fpirhc.runs.config.PlantConfig.
