# Which cost shape and step bound track best from a 0.5 m offset? (issue 24) An Optuna search (not a grid) on
# fig9 started 0.5 m off the nominal, for the lowest rms error against the nominal: the tracking cost's scale
# and exponent (the terminal cost following them, as in sweeps/cost_shape.yaml) and the bounded step's gain
# optimizer.A, with the bounded Newton direction (the rule whose step A bounds) and both controllers: the
# paper's adaptive tracking of qRealEst (track) and classical RHC applying F_opt (direct). 200 trials, two
# at a time, of 2 s each: about 7 minutes on 2 loaded cores. The study: <store>/studies/tune_fig9.db (resumed by name).
#   python -m fpirhc.sweep sweep=tune_fig9
#   python -m fpirhc.sweep sweep=tune_fig9 hydra.sweeper.n_trials=300     # 100 more trials of the same study
#   python -m fpirhc.analysis study tune_fig9                             # best trials, history, importances
description: Optuna search of cost.A_c x cost.alpha_c x optimizer.A x tracking.mode on fig9 from a 0.5 m offset (T = 2 s), lowest rms_error
params:
  hydra/sweeper: optuna
  hydra.sweeper.n_trials: 200
  hydra.sweeper.n_jobs: 2
  hydra.sweeper.sampler.seed: 24
  objective: rms_error
  objective.direction: minimize
  scenario: fig9
  q0_offset: "[0.5,-0.5]"
  T: 2
  optimizer.rule: newton_bounded
  tracking.mode: choice(track, direct)
  cost.A_c: tag(log, interval(1e-5, 1.0))
  cost.alpha_c: interval(2.0, 10.0)
  optimizer.A: tag(log, interval(1e-5, 1.0))
  cost.A_t: ${cost.A_c}
  cost.alpha_t: ${cost.alpha_c}
