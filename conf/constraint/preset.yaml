# constraint=preset (the default): the paper's constraint as fpirhc reads it (forward velocity, acceleration units).
# Override single keys on the command line, e.g. constraint.velocity=forward,backward,central
# The keys and their types are the fields of fpirhc.runs.config.ConstraintConfig.
