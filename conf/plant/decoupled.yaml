# The scenario's plant with the coupling spring removed (k12 = 0, as in Figs. 2 and 4).
k12: 0.0
