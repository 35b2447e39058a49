"""The captured fig9 horizon several test modules use: Table 1's model, the nominal from t = 0.7 s, the plant
``offset`` metres off it (1 m / -0.5 m: the force penalty is flat at F = 0, so the FPI rules miss the forces)."""
from __future__ import annotations

from functools import lru_cache

from fpirhc.method.costs import HorizonCosts
from fpirhc.method.horizon import HorizonProblem
from fpirhc.method.plant import TABLE1_EXACT, CoupledVanDerPol, approximate_params, free_motion

COSTS9 = HorizonCosts.from_params(1e-3, 8, 1e-3, 8, 1e2, 6, 1e4, 0.1)
"""The paper's fig9 costs."""
MODEL = CoupledVanDerPol(approximate_params(TABLE1_EXACT))


@lru_cache(maxsize=1)
def nominal_states():
    """The exact plant's free motion from rest, 1 s at dt = 1 ms (states (1001, 2, 2))."""
    _, Z, _ = free_motion(CoupledVanDerPol(TABLE1_EXACT), T=1.0)
    Z.flags.writeable = False
    return Z


def fig9_problem(N=6, offset=(1.0, -0.5), k=700, costs=COSTS9, model=MODEL) -> HorizonProblem:
    """The N-point horizon at step k with the plant ``offset`` off the nominal."""
    Z = nominal_states()
    z0 = Z[k].copy()
    z0[0] += offset
    return HorizonProblem(model, z0, Z[k:k + N, 0], 1e-3, costs)
