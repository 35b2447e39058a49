# One job after the other, in the launching process (Hydra's basic launcher).
defaults:
  - basic
