# Cost shape: scale A and exponent alpha of the tracking and terminal costs together (A_T = A_C,
# alpha_T = alpha_C), on the fig9 preset (9 jobs).
#   python -m fpirhc.sweep sweep=cost_shape
#   python -m fpirhc.sweep sweep=cost_shape cost.tamed=false              # the bare power law
description: cost.A_c x cost.alpha_c (terminal cost following) on fig9
params:
  scenario: fig9
  cost.A_c: [1e-3, 1e-2, 1e-1]
  cost.alpha_c: [4, 6, 8]
  cost.A_t: ${cost.A_c}
  cost.alpha_t: ${cost.alpha_c}
