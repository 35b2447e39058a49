"""Compile the method's kernels once, before parallel workers start.

numba caches compiled kernels on disk (``fpirhc.method._compile.CACHE_DIR``), but workers started before
the cache is written each compile everything again (about 110 s each on this project's 2-core machines). A
sweep therefore calls :func:`warm_up` in its driver first: the first time on a machine (or after an edit to
the method's sources) it compiles, afterwards it loads the cache in about a second.
"""
from __future__ import annotations

import time

import numpy as np

from ._compile import ENABLED
from .chains import chain_plants
from .closed_loop import ClosedLoop
from .costs import HorizonCosts
from .optimizer import STEP_RULES, OptimizerSettings
from .plant import TABLE1_EXACT, CoupledVanDerPol, approximate_params, free_motion
from .tracking import TrackingSettings

__all__ = ["warm_up"]


def warm_up(rules=tuple(r for r in STEP_RULES if r != "ipopt")) -> float:
    """Run a few steps of the closed loop with every step rule and both controllers; returns the seconds taken.

    Every kernel a run can reach is compiled or loaded by it (the kernels are generic over the plant, so one
    plant covers them all). Nothing when the kernels are not compiled (``FPIRHC_NUMBA=0``).
    """
    t0 = time.perf_counter()
    if not ENABLED:
        return 0.0
    exact, model = CoupledVanDerPol(TABLE1_EXACT), CoupledVanDerPol(approximate_params(TABLE1_EXACT))
    costs = HorizonCosts.from_params(1e-3, 8, 1e-3, 8, 1e2, 6, 1e4, 0.1)
    _, Z, _ = free_motion(exact, 0.05)
    with np.errstate(all="ignore"):
        for rule in rules:
            for mode in ("track", "direct"):
                loop = ClosedLoop(exact, model, costs, OptimizerSettings(rule=rule, iterations=2, jacobian_every=1),
                                  TrackingSettings(mode=mode), horizon=6)
                loop.run(0.008, Z)
        ClosedLoop(exact, model, costs, OptimizerSettings(), TrackingSettings(target="nominal"), horizon=6).run(0.008, Z)
        # the generic Newton step (every window but the paper's (2, 2)) and the third-order chain's plant functions
        ex3, mo3, z3 = chain_plants(2, order=3)
        _, Z3, _ = free_motion(ex3, 0.05, z0=z3)
        for rule in rules:
            ClosedLoop(ex3, mo3, costs, OptimizerSettings(rule=rule, iterations=2, jacobian_every=1), TrackingSettings(),
                       horizon=6).run(0.008, Z3)
    return time.perf_counter() - t0
