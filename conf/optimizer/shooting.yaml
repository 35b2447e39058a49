# Not in the paper: damped Newton on the reduced cost F -> cost(rollout(F), F) (single shooting), a converging
# solver of the same horizon NLP. optimizer.iterations is the most Newton steps; it stops at |grad Psi| <= tol
# (optimizer.stop=stall: also when |grad Psi|, within 100 tol, stalls at its round-off floor).
rule: shooting
iterations: 50
