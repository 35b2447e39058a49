# The bare power law |e/A|^alpha instead of log(1 + M |e/A|^alpha) (paper Fig. 4, right).
tamed: false
