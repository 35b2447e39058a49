# The constraint residual in position units: the second difference itself, (printed residual) x dt^2.
scale: position
