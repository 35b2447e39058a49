# Fig. 1's deformation applied to the optimisation, J as the approximate model (DESIGN.md 3).
rule: newton
