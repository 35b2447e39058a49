"""The method's settings, as the blocks of Fig. 1 take them: plain frozen dataclasses, one docstring per field.

No kernels here (numpy only): a sweep's driver composes and validates configurations, and hashes run ids,
without loading numba or the compiled kernels (its workers load them). Each block's module re-exports its
settings (``fpirhc.method.optimizer.OptimizerSettings`` is this module's).
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["JACOBIAN_MODES", "OptimizerSettings", "TrackingSettings", "ConstraintSettings", "STEP_RULES", "ITERATIVE_RULES",
           "CONVERGING_RULES", "BLOCKS", "WARM_STARTS", "HESSIANS", "TRACK_MODES", "TRACK_TARGETS", "INTEGRAL_REFS",
           "INTEGRAL_FROM", "CONSTRAINT_SCALES", "CONSTRAINT_VELOCITIES", "CHAINS", "STOP_RULES", "INDEFINITE_RULES",
           "constraint_conflict"]

# ---- the horizon optimisation (fpirhc.method.optimizer) ---------------------------------------------------
JACOBIAN_MODES = ("full", "coloured", "auto", "exact")
"""``optimizer.jacobian``: the paper's forward differences (full, coloured, whichever is cheaper) or the exact J
(:mod:`fpirhc.method.jacobian`). Here, not there, so that composing a config does not load numba."""
ITERATIVE_RULES = ("transpose", "newton", "lm", "gradient", "newton_bounded")
"""The rules that iterate with the finite-difference Jacobian (fpirhc's own solvers)."""
CONVERGING_RULES = ("shooting", "ipopt")
"""The rules that iterate to a tolerance: fpirhc's shooting Newton and the IPOPT reference."""
STEP_RULES = ITERATIVE_RULES + CONVERGING_RULES
"""Every allowed ``rule``."""

BLOCKS = ("all", "qFl", "dof", "element")
"""Scopes of the bounded (Dineva) step (``OptimizerSettings.block``)."""

WARM_STARTS = ("none", "shift")
"""Where a horizon's iteration starts (``OptimizerSettings.warm_start``)."""

HESSIANS = ("exact", "fd")
"""``optimizer.hessian`` of the shooting rule."""

STOP_RULES = ("tol", "stall")
"""``optimizer.stop`` of the shooting rule: |grad Psi| <= tol only, or also a stall at the round-off floor."""
INDEFINITE_RULES = ("convex", "shift")
"""``optimizer.indefinite`` of the shooting rule: the step where the exact Hessian is refused for inertia."""


@dataclass(frozen=True)
class OptimizerSettings:
    """Settings of the horizon optimisation."""

    rule: str = "transpose"
    """Step rule: 'transpose' (the paper as read: h = J^T grad Psi), 'newton' (Fig. 1 with J as the model),
    'lm', 'gradient' (h = grad Psi, no J), 'newton_bounded' (h = lstsq(J, grad Psi) with the bounded step),
    'shooting' or 'ipopt'. The paper: the deformation "that was used for the optimization of the horizon"."""
    iterations: int = 21
    """Internal steps per horizon (paper: 1, 100 or 21); for 'shooting' the most Newton steps."""
    jacobian_every: int = 10
    """Re-estimate J every this many steps (paper: 10)."""
    dx: float = 1e-10
    """Forward-difference step of the Jacobian (paper: 1e-10)."""
    A: float = 1e-3
    """Deformation gain (paper: 1e-3, 'very cautious')."""
    D: float = 0.3
    """Deformation offset D_ad (paper: 0.3)."""
    sign: float = -1.0
    """Deformation sign: -1 convergent (fpirhc), +1 as printed in the paper."""
    jacobian: str = "auto"
    """J by the paper's forward differences, 'full' (column by column), 'coloured' (banded groups, the same
    entries) or 'auto' (fewer evaluations); or 'exact' (not the paper's: the analytic second derivatives, the
    horizon NLP's KKT matrix; the forward differences at dx = 1e-10 differ from it by about 1e-5 of its largest
    entry, and the smallest eigenvalues of J^T J are where that shows)."""
    lm_mu: float = 1e-3
    """Initial LM damping relative to the largest diagonal entry of J^T J."""
    record_eigenvalues: bool = True
    """Compute the eigenvalues of J^T J of the last Jacobian of every horizon."""
    tol: float = 1e-8
    """'shooting': stop when |grad Psi| <= tol (the FPI rules always make ``iterations`` steps). The round-off
    floor of |grad Psi| on the paper's grid is about 1e-10; IPOPT at its tol = 1e-8 stops at 1e-11 .. 3e-8."""
    hessian_step: float = 1e-6
    """'shooting' with hessian='fd': relative forward-difference step of the reduced Hessian, h = hessian_step max(1, |F|)."""
    hessian: str = "exact"
    """'shooting': the Newton step's Hessian, 'exact' (second-order, Riccati recursion, O(N)) or 'fd' (forward
    differences of the reduced gradient, dense, shifted until Cholesky succeeds)."""
    block: str = "all"
    """Scope of the bounded step of 'transpose', 'gradient' and 'newton_bounded' (each scope moves by less than
    F(inf) - x* = 0.29 per step): 'all' (one step on the whole vector), 'qFl' (the q, F and lambda blocks each
    their own), 'dof' (per block and degree of freedom), 'element' (per variable). The paper's formula
    "rDef_{n+1} = (F(x + Ac ||h_n||) - x) h_n / ||h_n|| + rDef_n" does not say which vector h_n is."""
    warm_start: str = "none"
    """Where each horizon's iteration starts: 'none' (the paper: "the Lagrange multipliers and the control forces
    started from the 0 values, and the optimized trajectories were initiated with the nominal ones") or 'shift'
    (F and lambda of the previous horizon shifted by the horizon steps elapsed, the last one repeated; q still
    the nominal). 'ipopt' always starts from its own multiplier estimate."""
    stop: str = "tol"
    """'shooting': when the Newton iteration stops besides its ``iterations`` cap. 'tol' (the default): at |grad Psi|
    <= tol. 'stall': also when |grad Psi| is within 100 tol (the polished regime, ``_solver_kernels.POLISH_AT``) and
    has not fallen below half its reference value for 3 Newton steps (``optimizer.STALL_STEPS``,
    ``_solver_kernels.STALL_FACTOR``): the round-off floor of |grad Psi| lies above tol (order 3, N = 40, D >= 8:
    1e-8 .. 2e-8 at tol = 1e-8), where 'tol' runs to the cap. Such a solve ends with status 'stalled'. The other
    rules ignore it (as they ignore tol); see docs/DESIGN.md, section 7."""
    indefinite: str = "convex"
    """'shooting' with hessian='exact': the Newton step where the exact Hessian is not positive definite. 'convex'
    (the default): the convex model damped by mu I (Levenberg-Marquardt), also for an exact step longer than the
    trust radius. 'shift': in both cases first the exact Hessian plus delta I (IPOPT's inertia correction), delta
    grown x10 from 1e-4 of a stage's curvature scale (or a third of the last shift that worked) until positive
    definite with its step within the trust radius, the convex model only past 1e10 of that scale
    (``_solver_kernels.SHIFT_START`` etc.). The paper fixes neither; see docs/DESIGN.md, section 7."""

    def __post_init__(self):
        if self.rule not in STEP_RULES:
            raise ValueError(f"optimizer.rule={self.rule!r} unknown; allowed: {', '.join(STEP_RULES)}")
        if self.iterations < 0:
            raise ValueError(f"optimizer.iterations={self.iterations!r} must be >= 0")
        if self.jacobian_every < 1:
            raise ValueError(f"optimizer.jacobian_every={self.jacobian_every!r} must be >= 1")
        if not self.dx > 0:
            raise ValueError(f"optimizer.dx={self.dx!r} must be > 0")
        if self.jacobian not in JACOBIAN_MODES:
            raise ValueError(f"optimizer.jacobian={self.jacobian!r} unknown; allowed: {', '.join(JACOBIAN_MODES)}")
        if self.sign not in (-1.0, 1.0):
            raise ValueError(f"optimizer.sign={self.sign!r}; allowed: -1, 1")
        if not self.A > 0:
            raise ValueError(f"optimizer.A={self.A!r} must be > 0")
        if not self.tol >= 0:
            raise ValueError(f"optimizer.tol={self.tol!r} must be >= 0")
        if self.block not in BLOCKS:
            raise ValueError(f"optimizer.block={self.block!r} unknown; allowed: {', '.join(BLOCKS)}")
        if self.warm_start not in WARM_STARTS:
            raise ValueError(f"optimizer.warm_start={self.warm_start!r} unknown; allowed: {', '.join(WARM_STARTS)}")
        if not self.hessian_step > 0:
            raise ValueError(f"optimizer.hessian_step={self.hessian_step!r} must be > 0")
        if self.hessian not in HESSIANS:
            raise ValueError(f"optimizer.hessian={self.hessian!r} unknown; allowed: {', '.join(HESSIANS)}")
        if self.stop not in STOP_RULES:
            raise ValueError(f"optimizer.stop={self.stop!r} unknown; allowed: {', '.join(STOP_RULES)}")
        if self.indefinite not in INDEFINITE_RULES:
            raise ValueError(f"optimizer.indefinite={self.indefinite!r} unknown; allowed: "
                             f"{', '.join(INDEFINITE_RULES)}")


# ---- the tracking controller (fpirhc.method.tracking, fpirhc.method.kinematics) ------------------------
INTEGRAL_FROM = ("switch", "start")
"""When the PID integral starts: at the PD->PID switch or at the start of control."""

TRACK_MODES = ("track", "direct")
"""How the plant gets its force: 'track' (the paper: the tracking controller follows the horizon's trajectory)
or 'direct' (classical receding horizon control: the horizon's optimal forces F_opt are applied as they are)."""

TRACK_TARGETS = ("estimated", "optimized", "predicted", "nominal")
"""What the controller tracks in each horizon: qRealEst (paper Figs. 5, 9), qOpt (Fig. 4), the one-step model
prediction from consecutive qOpt points, or qN."""

INTEGRAL_REFS = ("track", "nominal")
"""What the PID integral integrates the plant's position against: the tracked trajectory, or the nominal."""


@dataclass(frozen=True)
class TrackingSettings:
    """Settings of the tracking controller."""

    target: str = "estimated"
    """Tracked trajectory: 'estimated' (qRealEst: the model under the optimised forces from the horizon's start),
    'optimized' (qOpt), 'predicted' (each point the model's one-step prediction from the qOpt points before it
    under F_opt) or 'nominal'."""
    adaptive: bool = True
    """Deform the desired response (True) or apply it as is (False)."""
    A: float = 1.0
    """Deformation gain (paper: 1.0 for tracking)."""
    D: float = 0.3
    """Deformation offset D_ad (paper: 0.3)."""
    sign: float = -1.0
    """Deformation sign: -1 convergent (fpirhc), +1 as printed in the paper."""
    Lambda: float = 6.0
    """Lambda of the kinematic block [1/s] (paper: 6)."""
    t_switch: float = 1.0
    """Time of the PD -> PID switch [s]; 0 = PID from the start. The paper says only 'later'."""
    integral_from: str = "switch"
    """PID integral starts at the 'switch' or at the 'start' of control."""
    integral_ref: str = "track"
    """The PID integral's reference: 'track' (the tracked trajectory, so all of the kinematic block acts on one
    error) or 'nominal', eq. (1a) as printed: "eInt(t) def= int_t0^t [qN(xi) - q(xi)] dxi"."""
    mode: str = "track"
    """'track': the tracking controller follows the horizon's trajectory (the paper's adaptive scheme); 'direct':
    the horizon's optimal forces are applied to the plant with no tracking controller (classical RHC, the scheme
    the paper's adaptive tracking replaces; on a coarse horizon grid each force is held for horizon_dt)."""

    def __post_init__(self):
        if self.target not in TRACK_TARGETS:
            raise ValueError(f"tracking.target={self.target!r} unknown; allowed: {', '.join(TRACK_TARGETS)}")
        if self.mode not in TRACK_MODES:
            raise ValueError(f"tracking.mode={self.mode!r} unknown; allowed: {', '.join(TRACK_MODES)}")
        if self.integral_ref not in INTEGRAL_REFS:
            raise ValueError(f"tracking.integral_ref={self.integral_ref!r} unknown; allowed: {', '.join(INTEGRAL_REFS)}")
        if self.integral_from not in INTEGRAL_FROM:
            raise ValueError(f"tracking.integral_from={self.integral_from!r} unknown; allowed: {', '.join(INTEGRAL_FROM)}")
        if not self.Lambda > 0:
            raise ValueError(f"tracking.Lambda={self.Lambda!r} must be > 0")
        if self.t_switch < 0:
            raise ValueError(f"tracking.t_switch={self.t_switch!r} must be >= 0")
        if self.sign not in (-1.0, 1.0):
            raise ValueError(f"tracking.sign={self.sign!r}; allowed: -1, 1")


# ---- the constraints (fpirhc.method.horizon) -------------------------------------------------------------
CONSTRAINT_SCALES = ("acceleration", "position", "force")
"""``constraint.scale``: the units of the constraints' residuals."""
CONSTRAINT_VELOCITIES = ("forward", "backward", "central")
"""``constraint.velocity``: the difference that gives the model its velocity."""


@dataclass(frozen=True)
class ConstraintSettings:
    """How the constraints discretise the model (paper Sec. 3: "The constraints within the horizon were
    formulated by the approximation as (qH(i+2) - 2 qH(i+1) + qH(i)) / dt^2 - q''H(i) = 0")."""

    scale: str = "acceleration"
    """The residual's units: 'acceleration' (the printed form, today), 'position' (times dt^n: the second
    difference itself) or 'force' (times the model's mass of each DoF). The optimum's q and F do not depend
    on it (its multipliers are divided by the weight); the fixed-point iteration's path does."""
    velocity: str = "forward"
    """The difference that gives q''H(i) its velocity at point i: 'forward' (q(i+1) - q(i)) / dt (explicit Euler,
    today), 'backward' (q(i) - q(i-1)) / dt or 'central' (q(i+1) - q(i-1)) / (2 dt). The paper blames "the
    finite element approximation of the 2nd time-derivatives in the constraints" for Fig. 4's delay. Orders
    other than 2 take 'forward' only."""

    def __post_init__(self):
        if self.scale not in CONSTRAINT_SCALES:
            raise ValueError(f"constraint.scale={self.scale!r} unknown; allowed: {', '.join(CONSTRAINT_SCALES)}")
        if self.velocity not in CONSTRAINT_VELOCITIES:
            raise ValueError(f"constraint.velocity={self.velocity!r} unknown; allowed: "
                             f"{', '.join(CONSTRAINT_VELOCITIES)}")


def constraint_conflict(optimizer: OptimizerSettings, constraint: ConstraintSettings) -> str:
    """Why these optimizer and constraint settings cannot run together, or ''. One rule, checked by the
    configuration (exit 2 before anything runs), the closed loop and the shooting solver."""
    if constraint.velocity != "forward" and optimizer.rule == "shooting" and optimizer.hessian == "exact":
        return (f"constraint.velocity={constraint.velocity} with optimizer.rule=shooting needs optimizer.hessian=fd "
                f"(the exact Hessian takes forward differences only)")
    return ""


# ---- the closed loop (fpirhc.method.closed_loop) ---------------------------------------------------------
CHAINS = ("plant", "estimated", "optimized")
"""Where a horizon's first n points come from (``chain``)."""
