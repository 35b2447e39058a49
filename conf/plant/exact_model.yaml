# The approximate model equals the exact plant (no Table 1 model error, as in Fig. 4).
model_error: false
