# Which reading of the paper draws fig7's figures? (issue 24) An Optuna search over the reading keys
# (fpirhc.results.readings.READING_KEYS but tracking.target; the grid of all of them is sweeps/readings_full.yaml)
# on fig7, whose runs the paper plots in Figs. 7 and 8 (F_opt, F applied, |grad Psi|, q'', the eigenvalues of
# J^T J), for two objectives at once: the fidelity score (the fraction of those quantities within half a decade
# of the paper's axis, maximised) and the mean decades off the axes (minimised): a Pareto front. 200 trials, two
# at a time, of 2 s each. The study: <store>/studies/tune_fidelity.db.
#   python -m fpirhc.sweep sweep=tune_fidelity
#   python -m fpirhc.analysis study tune_fidelity
description: Optuna search of the reading keys on fig7 (T = 2 s) for [fidelity_score (max), fidelity_decades (min)]
params:
  hydra/sweeper: optuna
  hydra.sweeper.n_trials: 200
  hydra.sweeper.n_jobs: 2
  hydra.sweeper.sampler.seed: 24
  objective: [fidelity_score, fidelity_decades]
  objective.direction: [maximize, minimize]
  scenario: fig7
  T: 2
  optimizer.block: choice(all, qFl, dof, element)
  optimizer.rule: choice(transpose, newton_bounded, gradient)
  optimizer.warm_start: choice(none, shift)
  chain: choice(plant, estimated, optimized)
  tracking.integral_ref: choice(track, nominal)
  constraint.scale: choice(acceleration, position, force)
  constraint.velocity: choice(forward, backward, central)
