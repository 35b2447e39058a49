"""Plant responses, partials, forces, Euler steps and free motion by vectorised numpy formulas."""
import numpy as np

from fpirhc.method.plant import ThirdOrderOscillator, VanDerPolChain


def _vdp_coupling(p, q):
    d = q[..., 1:] - q[..., :-1] - p.L12
    ad = np.abs(d)
    return ad ** p.sigma * np.sign(d), p.sigma * ad ** (p.sigma - 1.0)


def response(plant, z, F):
    """q^(n) for states z (..., n, D) and forces F (..., D)."""
    z = np.asarray(z, float)
    if isinstance(plant, ThirdOrderOscillator):
        q, v, acc = z[..., 0, :], z[..., 1, :], z[..., 2, :]
        return (-plant.k * q - plant.b * (q * q - plant.a ** 2) * v - plant.c * acc + F) / plant.m
    assert isinstance(plant, VanDerPolChain)
    p = plant.params
    m, k, L0, b, a2 = (np.asarray(v, float) for v in (p.m, p.k, p.L0, p.b, np.square(p.a)))
    q, v = z[..., 0, :], z[..., 1, :]
    y = q - L0
    force = -k * y - b * (y * y - a2) * v + F
    if plant.dof > 1 and p.k12 != 0.0:
        g, _ = _vdp_coupling(p, q)
        force = force.copy()
        force[..., :-1] += p.k12 * g
        force[..., 1:] -= p.k12 * g
    return force / m


def partials(plant, z, F):
    """(dr/dz (..., D, n, D), dr/dF (..., D, D))."""
    z = np.asarray(z, float)
    q, v = z[..., 0, :], z[..., 1, :]
    shape = q.shape[:-1]
    if isinstance(plant, ThirdOrderOscillator):
        dr_dz = np.empty(shape + (1, 3, 1))
        dr_dz[..., 0, 0, 0] = (-plant.k - 2.0 * plant.b * q[..., 0] * v[..., 0]) / plant.m
        dr_dz[..., 0, 1, 0] = -plant.b * (q[..., 0] ** 2 - plant.a ** 2) / plant.m
        dr_dz[..., 0, 2, 0] = -plant.c / plant.m
        return dr_dz, np.full(shape + (1, 1), 1.0 / plant.m)
    p = plant.params
    D = plant.dof
    m, k, L0, b, a2 = (np.asarray(v, float) for v in (p.m, p.k, p.L0, p.b, np.square(p.a)))
    y = q - L0
    dr_dz = np.zeros(shape + (D, 2, D))
    dq = np.zeros(shape + (D, D))
    idx = np.arange(D)
    dq[..., idx, idx] = -k - 2.0 * b * y * v
    if D > 1 and p.k12 != 0.0:
        _, dg = _vdp_coupling(p, q)
        kd = p.k12 * dg
        j = np.arange(D - 1)
        dq[..., j, j] -= kd
        dq[..., j, j + 1] += kd
        dq[..., j + 1, j] += kd
        dq[..., j + 1, j + 1] -= kd
    dr_dz[..., :, 0, :] = dq / m[:, None]
    dr_dz[..., idx, 1, idx] = -b * (y * y - a2) / m
    return dr_dz, np.broadcast_to(np.eye(D) / m[:, None], shape + (D, D))


def force(plant, z, r):
    """The F giving response r in state z (control-affine: r = a(z) + B(z) F)."""
    F0 = np.zeros(np.shape(r))
    a = response(plant, z, F0)
    _, B = partials(plant, z, F0)
    return np.linalg.solve(B, (np.asarray(r) - a)[..., None])[..., 0]


def euler_step(plant, z, F, dt):
    """(z_next, response) of one explicit Euler step of the chain of integrators."""
    r = response(plant, z, F)
    z_next = np.empty_like(z)
    z_next[..., :-1, :] = z[..., :-1, :] + dt * z[..., 1:, :]
    z_next[..., -1, :] = z[..., -1, :] + dt * r
    return z_next, r


def free_motion(plant, T, dt=1e-3, z0=None):
    """(t, Z, R) of the free motion (F = 0) by explicit Euler."""
    S = int(round(T / dt))
    z = np.zeros((plant.order, plant.dof)) if z0 is None else np.array(z0, float)
    Z = np.empty((S + 1,) + z.shape)
    R = np.empty((S + 1, plant.dof))
    F0 = np.zeros(plant.dof)
    Z[0] = z
    for s in range(S):
        Z[s + 1], R[s] = euler_step(plant, Z[s], F0, dt)
    R[S] = response(plant, Z[S], F0)
    return np.arange(S + 1) * dt, Z, R
