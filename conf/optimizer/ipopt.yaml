# The converged reference: the same horizon NLP solved by CasADi + IPOPT (needs casadi: pip install
# 'fpirhc[bench]'); optimizer.iterations and jacobian_every are ignored.
rule: ipopt
