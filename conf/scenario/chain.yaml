# @package _global_
# Scenario chain (beyond the paper): fig9's settings on a chain of plant.dof van der Pol oscillators built from
# the paper's two (fpirhc.method.chains; plant.dof=2, the preset, is fig9's plant). Every value comes from
# fpirhc.runs.scenarios.SCENARIOS['chain'].
scenario: chain
