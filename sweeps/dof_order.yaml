# Beyond the paper's two oscillators (issue 25): chains of D oscillators built from the paper's two (plant.dof,
# fpirhc.method.chains) of order 2 (scenario=chain) and 3 (scenario=third_order: accelerations lagged by
# plant.tau = 50 ms), each with the paper's iteration (transpose, 21 steps) and fpirhc's converged optimum
# (shooting): 5 x 2 x 2 = 20 jobs of 2 s, fig9's costs, tracking and Table 1's model error (repeated per pair).
#   python -m fpirhc.sweep sweep=dof_order
#   python analysis/dof_study.py                 # runs what is missing, plots error, |grad Psi| and speed against D
description: plant.dof x order (chain, third_order) x step rule (transpose, shooting), fig9's costs, T = 2 s
params:
  scenario: [chain, third_order]
  plant.dof: [1, 2, 4, 8, 16]
  optimizer.rule: [transpose, shooting]
  T: 2
