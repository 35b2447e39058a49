# The paper's 2-DoF coupled van der Pol plant (eq. 9, Table 1); other plant values: the scenario's.
name: coupled_vdp
