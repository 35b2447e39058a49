# len(plant.m) van der Pol oscillators in a chain; set plant.m, plant.k, ... to lists of that length.
name: vdp_chain
