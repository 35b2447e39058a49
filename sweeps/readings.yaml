# Which reading of the paper reproduces it? (issue 9) The open choices that change what the horizon
# optimisation does, on the scenarios that carry the paper's evidence: 5 scenarios x 4 scopes of the bounded
# step x 3 step directions x 2 warm starts x 2 horizon starts = 240 jobs of 2 s.
#   optimizer.block       scope of Dineva's bound: the whole vector, the q/F/lambda blocks, per DoF, per variable
#   optimizer.rule        h = J^T grad Psi (the paper as read), lstsq(J, grad Psi) bounded, grad Psi itself
#   optimizer.warm_start  F = lambda = 0 at every horizon (the paper's sentence), or the previous ones shifted
#   chain                 a horizon starts at the plant's state, or at the previous qOpt's last points
# A fractional design: tracking.integral_ref, tracking.target=predicted and chain=estimated are keys too but
# left out of the product (they do not act on the optimisation); run them with overrides on top.
#   python -m fpirhc.sweep sweep=readings
#   python -m fpirhc.paper --readings              # the ranking against the paper's figures: readings.md
description: optimizer.block x optimizer.rule x optimizer.warm_start x chain on fig4, fig5, fig5_nonadaptive, fig7, fig9 (T = 2 s)
params:
  scenario: [fig4, fig5, fig5_nonadaptive, fig7, fig9]
  optimizer.block: [all, qFl, dof, element]
  optimizer.rule: [transpose, newton_bounded, gradient]
  optimizer.warm_start: [none, shift]
  chain: [plant, optimized]
  T: 2
