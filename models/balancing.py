"""Power balancing laws: projections, integrating updates and injection limits.

Implements section 3 of Saxen et al., "Power Balancing of Internal Combustion Engines -
A Time and Frequency Domain Analysis" (the paper): the projections eqs. (12)-(13), the
integrating update eq. (14) with the full gain K = -mu A^-1 and the diagonal law
eq. (17) of Walter et al., plus a frequency-domain balancer in the spirit of Ostman and
Toivonen (2008) and Macian et al. (2006) that drives the low torque orders to zero
through their sensitivity to the injections, under the same decoupling condition.

All arrays are indexed by cylinder number - 1; work in [J], injection durations in [s].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from models.errors import ModelError

#: Largest change of the total work allowed by the decoupling condition, as a fraction of E_tot.
DECOUPLING_TOLERANCE = 0.005


def _check_n(n) -> int:
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise ModelError(f"n_cyl: must be an integer >= 1, got {n!r}")
    return int(n)


def _vector(name: str, x, n: int | None = None) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim != 1 or (n is not None and a.shape[0] != n):
        want = f"({n},)" if n is not None else "1-D"
        raise ModelError(f"{name}: has shape {a.shape}; expected {want}")
    if not np.all(np.isfinite(a)):
        raise ModelError(f"{name}: must be finite, got {a}")
    return a


def _square(name: str, M, n: int | None = None) -> np.ndarray:
    a = np.asarray(M, dtype=float)
    if a.ndim != 2 or a.shape[0] != a.shape[1] or (n is not None and a.shape[0] != n):
        want = f"({n}, {n})" if n is not None else "square"
        raise ModelError(f"{name}: has shape {a.shape}; expected {want}")
    if not np.all(np.isfinite(a)):
        raise ModelError(f"{name}: must be finite")
    return a


def check_mu(mu) -> float:
    """Return the step length mu as a float; refuse mu outside the open interval (0, 2).

    The closed loop E_ub(k+1) = (1 - mu) E_ub(k) converges only for 0 < mu < 2 (section 3).
    """
    try:
        m = float(mu)
    except (TypeError, ValueError):
        raise ModelError(f"mu: must be a number in (0, 2), got {mu!r}") from None
    if not (0.0 < m < 2.0):
        raise ModelError(
            f"mu: must lie in the open interval (0, 2) for the balancing loop to converge "
            f"(|1 - mu| < 1), got {m}"
        )
    return m


def P_ub(n: int) -> np.ndarray:
    """Orthogonal projection onto the nullspace of 1^T, eq. (12): I - 1 1^T / N."""
    n = _check_n(n)
    return np.eye(n) - np.full((n, n), 1.0 / n)


def P_bal(n: int) -> np.ndarray:
    """Orthogonal projection onto the range of 1, eq. (13): 1 1^T / N."""
    n = _check_n(n)
    return np.full((n, n), 1.0 / n)


def unbalance(E) -> np.ndarray:
    """E_ub = P_ub E, eq. (12): the deviations E_n - E_bar [J]."""
    E = _vector("E", E)
    return E - E.mean()


def unbalance_std(E) -> float:
    """Standard deviation of E_n - E_bar (population, ddof = 0) [J]."""
    return float(np.std(_vector("E", E)))


def gain_full(A, mu) -> np.ndarray:
    """Full gain K = -mu A^-1 for overlapping work phases (section 3).

    Parameters
    ----------
    A : (N, N) sensitivity dE/du [J/s], eq. (15).
    mu : step length in (0, 2).
    """
    A = _square("A", A)
    mu = check_mu(mu)
    cond = np.linalg.cond(A)
    if not np.isfinite(cond) or cond > 1e12:
        raise ModelError(
            f"A: is singular or nearly so (condition number {cond:.3g}); cannot form K = -mu A^-1"
        )
    return -mu * np.linalg.inv(A)


def gain_diagonal(a, n: int, mu) -> np.ndarray:
    """Diagonal gain K = -(mu / a) I of eq. (17) (Walter et al. 2008).

    Parameters
    ----------
    a : diagonal sensitivity dE_n/du_n [J/s], nonzero.
    n : number of cylinders.
    mu : step length in (0, 2).
    """
    n = _check_n(n)
    mu = check_mu(mu)
    a = float(a)
    if not np.isfinite(a) or a == 0.0:
        raise ModelError(f"a: diagonal sensitivity must be finite and nonzero, got {a}")
    return -(mu / a) * np.eye(n)


def update_step(E, K) -> np.ndarray:
    """Injection change du = K P_ub E of the integrating law eq. (14) [s]."""
    E = _vector("E", E)
    K = _square("K", K, E.shape[0])
    return K @ unbalance(E)


def diagonal_convergence_factor(A, mu) -> float:
    """Spectral radius of P_ub (I - (mu/a) A) on range(P_ub) for the diagonal law (17).

    a is the mean diagonal of A. The diagonal law converges if the value is below 1,
    which holds for diagonally dominant A and a small enough mu (section 3).
    """
    A = _square("A", A)
    mu = check_mu(mu)
    n = A.shape[0]
    a = float(np.mean(np.diag(A)))
    P = P_ub(n)
    M = P @ (np.eye(n) - (mu / a) * A) @ P
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def diagonal_mu_limit(A) -> float:
    """Largest mu for which the diagonal law (17) converges on A (a = mean diagonal).

    With lambda_i the eigenvalues of P_ub A P_ub / a on range(P_ub), the factor is
    max |1 - mu lambda_i| < 1, i.e. mu < min 2 Re(lambda_i) / |lambda_i|^2; 0 if some
    Re(lambda_i) <= 0 (no mu converges).
    """
    A = _square("A", A)
    n = A.shape[0]
    a = float(np.mean(np.diag(A)))
    P = P_ub(n)
    # restrict to range(P_ub) with an orthonormal basis Q of the nullspace of 1^T
    Q = _nullspace_basis(np.ones(n))
    lam = np.linalg.eigvals(Q.T @ P @ (A / a) @ P @ Q)
    if np.any(lam.real <= 0):
        return 0.0
    return float(np.min(2.0 * lam.real / np.abs(lam) ** 2))


# ----------------------------------------------------------------------------- frequency domain


def order_step(M_orders, S_orders, g, mu) -> np.ndarray:
    """Injection change that drives the low torque orders towards zero, decoupled.

    Solves min ||M + S du|| over du with g^T du = 0 (the decoupling condition: g = 1^T A,
    the sensitivity of the total work to u), by least squares on the nullspace of g^T with
    real and imaginary parts stacked, and returns mu times that du. This is the
    frequency-domain counterpart of eq. (14): an integrating law on the order vector.

    Parameters
    ----------
    M_orders : (n_o,) complex torque orders [N m] of the reconstructed torque, e.g. the
        orders 0.5 .. below the ignition order.
    S_orders : (n_o, N) complex sensitivity dM_o/du_n [N m/s].
    g : (N,) gradient of the total work with respect to u [J/s] (1^T A).
    mu : step length in (0, 2).
    """
    mu = check_mu(mu)
    M = np.asarray(M_orders, dtype=complex).ravel()
    S = np.asarray(S_orders, dtype=complex)
    if S.ndim != 2 or S.shape[0] != M.shape[0]:
        raise ModelError(f"S_orders: has shape {S.shape}; expected ({M.shape[0]}, N_cyl)")
    g = _vector("g", g, S.shape[1])
    N = _nullspace_basis(g)
    SN = S @ N
    lhs = np.vstack([SN.real, SN.imag])
    rhs = -np.concatenate([M.real, M.imag])
    z, *_ = np.linalg.lstsq(lhs, rhs, rcond=None)
    return mu * (N @ z)


def _nullspace_basis(g: np.ndarray) -> np.ndarray:
    """Orthonormal basis (N, N-1) of the vectors orthogonal to g."""
    n = g.shape[0]
    if not np.any(g):
        raise ModelError("g: total-work sensitivity is zero; decoupling is undefined")
    q, _ = np.linalg.qr(np.column_stack([g, np.eye(n)]))
    return q[:, 1:n]


# ----------------------------------------------------------------------------- limits


@dataclass(frozen=True)
class LimitedStep:
    """An injection change after the limits [s].

    du : the change actually applied [s].
    bound : bool (N,), cylinders held at a limit.
    scale : factor (0..1] applied to the free cylinders' step when holding the bound
        ones and restoring decoupling needed it (1.0 when the limits did not bind).
    """

    du: np.ndarray
    bound: np.ndarray
    scale: float

    @property
    def binds(self) -> bool:
        return bool(np.any(self.bound)) or self.scale < 1.0


def limit_step(u_prev, du, u_min, u_max, g) -> LimitedStep:
    """Keep u_prev + du inside [u_min, u_max] without breaking decoupling g^T du = 0.

    Active set: a cylinder whose new u leaves the range is held at the limit; the other
    cylinders absorb the total-work change that this causes (minimum-norm correction along
    g restricted to the free cylinders), repeated until no free cylinder leaves the range.
    If the correction itself cannot stay inside the range, the whole step is scaled back
    (a scaled decoupled step is still decoupled). Returns a LimitedStep saying what bound.

    Parameters
    ----------
    u_prev, du : (N,) current injections and the proposed change [s].
    u_min, u_max : scalars or (N,) physical injection range [s].
    g : (N,) sensitivity of the total work to u [J/s] (1^T A).
    """
    u_prev = _vector("u_prev", u_prev)
    n = u_prev.shape[0]
    du = _vector("du", du, n)
    g = _vector("g", g, n)
    lo = np.broadcast_to(np.asarray(u_min, dtype=float), (n,)).copy()
    hi = np.broadcast_to(np.asarray(u_max, dtype=float), (n,)).copy()
    if np.any(lo >= hi):
        raise ModelError(f"u_min, u_max: need u_min < u_max, got {lo} and {hi}")
    if np.any(u_prev < lo - 1e-15) or np.any(u_prev > hi + 1e-15):
        raise ModelError(f"u_prev: {u_prev} lies outside the injection range [{lo}, {hi}]")
    target = g @ du
    bound = np.zeros(n, dtype=bool)
    step = du.copy()
    for _ in range(n + 1):
        new = u_prev + step
        out = (~bound) & ((new < lo) | (new > hi))
        if not np.any(out):
            break
        bound |= out
        step[bound] = np.clip(u_prev + step, lo, hi)[bound] - u_prev[bound]
        free = ~bound
        if not np.any(free) or not np.any(g[free]):
            step[:] = 0.0
            return LimitedStep(step, bound, 0.0)
        miss = g @ step - target
        step[free] -= g[free] * miss / (g[free] @ g[free])
    # The correction along g may still push a free cylinder out: scale back the whole step
    # relative to the original decoupled du until it fits.
    new = u_prev + step
    scale = 1.0
    if np.any(new < lo - 1e-15) or np.any(new > hi + 1e-15):
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(
                du > 0, (hi - u_prev) / du, np.where(du < 0, (lo - u_prev) / du, np.inf)
            )
        scale = float(np.clip(np.min(room), 0.0, 1.0))
        step = scale * du
        bound = np.isclose(u_prev + step, lo) | np.isclose(u_prev + step, hi)
    return LimitedStep(step, bound, scale)


def total_work_change(A, du) -> float:
    """Predicted change of the total work 1^T A du [J], eq. (15)."""
    A = _square("A", A)
    return float(np.sum(A @ _vector("du", du, A.shape[0])))
