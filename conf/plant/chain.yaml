# plant.dof van der Pol oscillators built from the plant lists as a pattern (fpirhc.method.chains): set plant.dof=D.
name: chain
dof: 2
