# The default launcher: joblib (loky processes), two jobs at a time (the machine has 2 cores).
# More: hydra.launcher.n_jobs=4; all cores: hydra.launcher.n_jobs=-1.
defaults:
  - joblib

n_jobs: 2
