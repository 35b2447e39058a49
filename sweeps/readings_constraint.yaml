# Which reading of the paper reproduces it? (issue 9) The constraint's two open choices, crossed with the step
# direction of the paper as read (transpose) and of the best-ranked reading of sweeps/readings.yaml
# (newton_bounded); the other reading keys at their defaults: 5 scenarios x 3 scales x 3 velocities x 2 rules
# = 90 jobs of 2 s (a fractional design: crossing them with every reading of sweeps/readings.yaml would be
# 2,160 jobs).
#   constraint.scale      the residual's units: acceleration (as printed), position (x dt^2), force (x the mass)
#   constraint.velocity   the difference that feeds q''H(i) its velocity: forward, backward, central
#   python -m fpirhc.sweep sweep=readings_constraint
#   python -m fpirhc.paper --readings              # ranks these with sweeps/readings.yaml: readings.md
description: constraint.scale x constraint.velocity x optimizer.rule on fig4, fig5, fig5_nonadaptive, fig7, fig9 (T = 2 s)
params:
  scenario: [fig4, fig5, fig5_nonadaptive, fig7, fig9]
  constraint.scale: [acceleration, position, force]
  constraint.velocity: [forward, backward, central]
  optimizer.rule: [transpose, newton_bounded]
  T: 2
