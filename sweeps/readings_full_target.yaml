# The whole space of readings, its second half (issue 23): tracking.target=predicted (each tracked point the
# model's one-step prediction from the qOpt points before it, a reading of "qRealEst") on the scenarios whose
# tracker follows qRealEst (fig4 tracks qOpt, as its text says, and keeps it: its runs of
# sweeps/readings_full.yaml serve both values), crossed with every other key of sweeps/readings_full.yaml:
# 1,296 readings x 4 scenarios = 5,184 jobs.
#   python -m fpirhc.sweep sweep=readings_full_target store=...
description: tracking.target=predicted x the full product of the other open-choice keys on fig5, fig5_nonadaptive, fig7, fig9 (T = 2 s)
params:
  scenario: [fig5, fig5_nonadaptive, fig7, fig9]
  tracking.target: predicted
  optimizer.block: [all, qFl, dof, element]
  optimizer.rule: [transpose, newton_bounded, gradient]
  optimizer.warm_start: [none, shift]
  chain: [plant, estimated, optimized]
  tracking.integral_ref: [track, nominal]
  constraint.scale: [acceleration, position, force]
  constraint.velocity: [forward, backward, central]
  T: 2
