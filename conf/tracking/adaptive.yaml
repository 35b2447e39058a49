# Adaptive deformation of q''_des on.
adaptive: true
