# Not in the paper: damped Newton on the reduced cost F -> cost(rollout(F), F) (single shooting), a converging
# solver of the same horizon NLP. optimizer.iterations is the most Newton steps; it stops at |grad Psi| <= tol
# (optimizer.stop=stall: also when |grad Psi|, within 100 tol, stalls at its round-off floor).
# Where the exact Hessian is not positive definite: optimizer.indefinite=convex (the default: the convex
# model damped by mu I) or shift (the exact Hessian plus delta I, delta grown until positive definite).
rule: shooting
iterations: 50
