# The model's velocity at point i from the backward difference (q(i) - q(i-1)) / dt.
velocity: backward
