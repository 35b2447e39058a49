# The whole space of readings (issue 23): the full product of the paper's open choices on the scenarios that
# carry its evidence, at T = 2 s: 4 scopes x 3 FPI directions x 2 warm starts x 3 horizon starts x 2 integral
# references x 3 constraint scales x 3 velocities = 1,296 readings x 5 scenarios = 6,480 jobs.
#   optimizer.block       scope of Dineva's bound: the whole vector, the q/F/lambda blocks, per DoF, per variable
#   optimizer.rule        the FPI directions: J^T grad Psi (the paper as read), lstsq(J, grad Psi) bounded, grad Psi
#   optimizer.warm_start  F = lambda = 0 at every horizon (the paper's sentence), or the previous ones shifted
#   chain                 a horizon starts at the plant's state, the previous qRealEst's or qOpt's last points
#   tracking.integral_ref the PID integral integrates against the tracked trajectory, or the nominal (eq. 1a)
#   constraint.scale      the residual's units: acceleration (as printed), position (x dt^2), force (x the mass)
#   constraint.velocity   the difference that feeds q''H(i) its velocity: forward, backward, central
# tracking.target is the scenario's here (qOpt for fig4, qRealEst for the others); its other reading,
# `predicted`, applies only where the paper names qRealEst: sweeps/readings_full_target.yaml.
#   python -m fpirhc.sweep sweep=readings_full store=...
#   python -m fpirhc.paper --readings --readings-only   # both halves, the leaders' extra runs, readings.md (make readings)
description: the full product of the open-choice keys on fig4, fig5, fig5_nonadaptive, fig7, fig9 (T = 2 s)
params:
  scenario: [fig4, fig5, fig5_nonadaptive, fig7, fig9]
  optimizer.block: [all, qFl, dof, element]
  optimizer.rule: [transpose, newton_bounded, gradient]
  optimizer.warm_start: [none, shift]
  chain: [plant, estimated, optimized]
  tracking.integral_ref: [track, nominal]
  constraint.scale: [acceleration, position, force]
  constraint.velocity: [forward, backward, central]
  T: 2
