# The model's velocity at point i from the central difference (q(i+1) - q(i-1)) / (2 dt).
velocity: central
