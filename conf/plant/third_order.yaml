# The chain of plant.dof oscillators with its accelerations lagged by plant.tau (order 3): set plant.dof=D.
name: third_order
dof: 2
