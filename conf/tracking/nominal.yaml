# Track the nominal trajectory, no horizon optimisation: a pure adaptive-tracking baseline.
target: nominal
