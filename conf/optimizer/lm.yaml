# Levenberg-Marquardt on grad Psi = 0: a non-FPI reference (DESIGN.md 3).
rule: lm
