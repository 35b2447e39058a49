# Adaptive deformation off: q''_def = q''_des (paper Fig. 5, left).
adaptive: false
