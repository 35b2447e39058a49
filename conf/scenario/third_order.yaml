# @package _global_
# Scenario third_order (beyond the paper): fig9's settings on the chain of plant.dof oscillators whose
# accelerations lag by plant.tau (order 3; fpirhc.method.chains). Every value comes from
# fpirhc.runs.scenarios.SCENARIOS['third_order'].
scenario: third_order
