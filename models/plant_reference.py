"""Reference integration of the plant equations (eq. (1)) with scipy's solve_ivp.

The same model as models/plant.py (same tables, matrices, angle convention) written as a
first-order ODE in the deviation from rigid rotation and integrated by an adaptive
high-order Runge-Kutta method at tight tolerance: the yardstick for the plant's
stepping in tests and benchmarks.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from models.errors import SimulationError


def reference_speeds(
    plant, t_eval, rtol: float = 1e-10, atol: float = 1e-12, method: str = "DOP853"
):
    """Speeds of every mass [rad/s] at `t_eval` (absolute times > plant.t), from the plant's current state.

    The fuel of every cylinder is held at `plant.fuel_kg`: valid for constant injection
    equal to the latched one (stationary runs). Returns an array (n_mass, len(t_eval)).
    """
    e, sm = plant.engine, plant.matrices
    n = e.n_mass
    cr = np.array(e.crank_index)
    x_f0 = -plant._phi0
    base = -plant._tdc - x_f0
    w_s, q, fric = plant.w_s, plant.fuel_kg.copy(), e.friction_torque_Nm
    j_rot_c = e.inertia_kg_m2[cr]
    J = sm.J.copy()
    K, C = sm.K, sm.C
    evaluate = plant.tables.evaluate

    def rhs(t, s):
        x, v = s[:n], s[n:]
        tv = evaluate(w_s * t + base + x[cr])
        f = np.zeros(n)
        f[cr] = tv[:, 0] + q * tv[:, 1] - fric - 0.5 * tv[:, 3] * (w_s + v[cr]) ** 2
        J[cr] = j_rot_c + tv[:, 2]
        return np.concatenate([v, (f - C @ v - K @ x) / J])

    x0 = plant.angles - w_s * plant.t - plant._phi0
    v0 = plant.speeds - w_s
    t_eval = np.asarray(t_eval, dtype=float)
    sol = solve_ivp(
        rhs,
        (plant.t, t_eval[-1]),
        np.concatenate([x0, v0]),
        method=method,
        t_eval=t_eval,
        rtol=rtol,
        atol=atol,
    )
    if not sol.success:
        raise SimulationError(f"t = {sol.t[-1]:.6f} s: reference integration failed: {sol.message}")
    return w_s + sol.y[n:]
