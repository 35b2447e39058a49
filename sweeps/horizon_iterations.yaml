# Horizon length x iteration count x step rule on the fig9 preset (27 jobs): the paper's open question
# (do longer horizons reduce the delay?) and the cost of the iteration.
#   python -m fpirhc.sweep sweep=horizon_iterations
#   python -m fpirhc.sweep sweep=horizon_iterations scenario=fig5 T=2     # another preset, shorter
description: horizon x optimizer.iterations x optimizer.rule on fig9
params:
  scenario: fig9
  +horizon: [6, 10, 20]
  optimizer.iterations: [1, 21, 100]
  optimizer.rule: [transpose, newton, lm]
