# PID-type kinematic block from t = 0 (the paper reports this diverges; PD then PID does not).
t_switch: 0.0
