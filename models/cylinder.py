"""One cylinder: crank-slider kinematics, single-zone pressure, Wiebe heat release, gas torque.

The pressure is a function of the local crank angle theta (0 = firing TDC, one cycle
is theta in [-pi, 3 pi), BDC before compression to the same BDC) and is exactly linear
in the fuel delivered for the cycle:

    p(theta; m_f) = p_motored(theta) + m_f * p_comb_per_kg(theta).

The motored part is the polytropic compression and expansion with exponent
n_compression and the gas exchange; the combustion part is the difference between the
fired trace (exponent blended from n_compression to n_expansion with the burned
fraction, single-zone heat release dp/dtheta = [(k - 1) dQ/dtheta - k p dV/dtheta] / V)
at the reference fuel of the operating point and the motored trace, per kg of fuel.
The fired trace is therefore exact at the reference fuel and the balancing sensitivity
acts on the combustion part only (engine-data.md, lessons).

Gas torque T = (p - p_crankcase) A ds/dtheta and the oscillating inertia
J_osc(theta) = m_osc (ds/dtheta)^2 with its derivative (the 1/2 J' phi_dot^2 term of
eq. (1) of the paper) are tabulated on a fine grid and interpolated by a periodic
cubic spline, so that the plant and the reference integration share one smooth model.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline

from models.engine_data import EngineData
from models.errors import ModelError

THETA0 = -math.pi  # start of the tabulated cycle (BDC before compression) [rad]
CYCLE = 4.0 * math.pi  # one four-stroke cycle [rad]
GAS_EXCHANGE_BLEND = math.radians(20.0)  # half width of the exhaust-to-intake blend at 360 deg


# ---------------------------------------------------------------- kinematics
def piston_position(theta, r, lam):
    """Piston distance from TDC s(theta) = r [1 - cos th + (1 - sqrt(1 - lam^2 sin^2 th)) / lam] [m]."""
    sn = np.sin(theta)
    return r * (1.0 - np.cos(theta) + (1.0 - np.sqrt(1.0 - (lam * sn) ** 2)) / lam)


def piston_lever(theta, r, lam):
    """ds/dtheta = r [sin th + lam sin th cos th / sqrt(1 - lam^2 sin^2 th)] [m/rad]."""
    sn, cs = np.sin(theta), np.cos(theta)
    return r * (sn + lam * sn * cs / np.sqrt(1.0 - (lam * sn) ** 2))


def piston_lever_derivative(theta, r, lam):
    """d^2s/dtheta^2 [m/rad^2]."""
    sn, cs = np.sin(theta), np.cos(theta)
    d = 1.0 - (lam * sn) ** 2
    return r * (cs + lam * ((cs * cs - sn * sn) / np.sqrt(d) + lam**2 * sn * sn * cs * cs / d**1.5))


def volume(theta, e: EngineData):
    """Cylinder volume V = V_c + A s(theta) [m^3], V_c = V_d / (eps - 1)."""
    vc = e.displacement_m3 / (e.compression_ratio - 1.0)
    return vc + e.piston_area_m2 * piston_position(theta, e.crank_radius_m, e.lambda_rod)


def volume_derivative(theta, e: EngineData):
    """dV/dtheta = A ds/dtheta [m^3/rad]."""
    return e.piston_area_m2 * piston_lever(theta, e.crank_radius_m, e.lambda_rod)


# ---------------------------------------------------------------- combustion
def wiebe(theta, e: EngineData):
    """Burned mass fraction x_b and dx_b/dtheta [1/rad] of the (single or multiple) Wiebe law.

    Each part j: x_j = (1 - exp(-a tau^(m_j + 1))) / (1 - exp(-a)), tau = (theta - soc -
    delay_j) / duration_j in [0, 1], normalised so that all fuel has burned at tau = 1.
    """
    theta = np.asarray(theta, dtype=float)
    a = e.wiebe_a
    norm = 1.0 - math.exp(-a)
    x = dx = 0.0  # ufuncs only (no np.clip, zeros_like): cheap on the scalars of solve_ivp
    for f, d, w, m in zip(e.wiebe_fraction, e.wiebe_delay_rad, e.wiebe_duration_rad, e.wiebe_shape):
        tau = np.minimum(np.maximum((theta - e.soc_rad - d) / w, 0.0), 1.0)
        ex = np.exp(-a * tau ** (m + 1.0))
        x = x + f * (1.0 - ex) / norm
        inside = (tau > 0.0) & (tau < 1.0)
        dx = dx + np.where(inside, f * a * (m + 1.0) * tau**m * ex / (norm * w), 0.0)
    return x, dx


# ---------------------------------------------------------------- injector
def delivered_fuel_kg(u_s, e: EngineData, gain=1.0, offset_kg=0.0):
    """Fuel per cycle m_f = gain k (u - u_dead)^+ + offset, never negative [kg].

    `gain` and `offset_kg` are the per-cylinder injector errors (1 and 0 when ideal).
    """
    u = np.asarray(u_s, dtype=float)
    return np.maximum(
        gain * e.injector_rate_kg_s * np.maximum(u - e.injector_dead_time_s, 0.0) + offset_kg, 0.0
    )


def injection_for_fuel_s(m_f_kg, e: EngineData):
    """Injection duration that delivers `m_f_kg` with an ideal injector [s]."""
    return e.injector_dead_time_s + np.asarray(m_f_kg, dtype=float) / e.injector_rate_kg_s


# ---------------------------------------------------------------- pressure
def _gas_exchange(theta, p_exh, p_int):
    """Pressure outside the closed part: exhaust stroke at p_exh, intake at p_int [Pa]."""
    b = np.clip(
        (theta - (2.0 * math.pi - GAS_EXCHANGE_BLEND)) / (2.0 * GAS_EXCHANGE_BLEND), 0.0, 1.0
    )
    w = 0.5 - 0.5 * np.cos(math.pi * b)
    p = p_exh + (p_int - p_exh) * w
    return np.where(theta < 0.0, p_int, p)


def _closed_traces(theta, e: EngineData, p_ivc):
    """Motored, fired-at-zero-fuel and per-kg heat-release pressure at `theta` in [IVC, EVO + blowdown].

    Returns (p_mot, p_b, p_r): p_mot = p_ivc (V_ivc / V)^n_c; p_b and p_r solve the
    single-zone equation with the blended exponent k(theta) = n_c + (n_e - n_c) x_b(theta)
    and respectively no heat release / unit fuel mass and zero initial pressure, so that
    the fired trace at fuel m is p_b + m p_r (the equation is linear in p and Q).
    """
    v_ivc = volume(e.ivc_rad, e)
    p_mot = p_ivc * (v_ivc / volume(theta, e)) ** e.n_compression
    q_per_kg = e.combustion_efficiency * e.lhv_J_kg

    def rhs(th, p):
        xb, dxb = wiebe(th, e)
        k = e.n_compression + (e.n_expansion - e.n_compression) * xb
        v, dv = volume(th, e), volume_derivative(th, e)
        return np.array([-k * p[0] * dv / v, ((k - 1.0) * q_per_kg * dxb - k * p[1] * dv) / v])

    # before the start of combustion x_b = 0 and the fired trace is the motored one
    p_b, p_r = p_mot.copy(), np.zeros_like(theta)
    fired = theta > e.soc_rad
    p_soc = p_ivc * (v_ivc / volume(e.soc_rad, e)) ** e.n_compression
    sol = solve_ivp(
        rhs,
        (e.soc_rad, theta[-1]),
        [p_soc, 0.0],
        method="DOP853",
        t_eval=theta[fired],
        rtol=1e-11,
        atol=[1e-6, 1e-3],
        max_step=math.radians(0.5),
    )
    if not sol.success:
        raise ModelError(f"pressure integration failed: {sol.message}")
    p_b[fired], p_r[fired] = sol.y
    return p_mot, p_b, p_r


@dataclasses.dataclass(frozen=True)
class CylinderTables:
    """Tabulated cycle of one cylinder at an operating point; every cylinder of the engine shares it.

    Attributes
    ----------
    theta : grid on [-pi, 3 pi], uniform [rad]
    p_motored_Pa, p_comb_Pa_per_kg : the two parts of the pressure on the grid
    torque_motored_Nm, torque_comb_Nm_per_kg : gas torque parts (p - p_crankcase) A ds/dtheta
    j_osc_kg_m2, dj_osc_kg_m2 : oscillating inertia m_osc (ds/dtheta)^2 and its derivative
    work_motored_J, work_comb_J_per_kg : closed integrals of p dV of the two parts, so that
        the indicated work of a cycle with fuel m_f is work_motored_J + m_f work_comb_J_per_kg
    fuel_ref_kg : the fuel at which the fired trace is exact (the operating point)
    """

    theta: np.ndarray
    p_motored_Pa: np.ndarray
    p_comb_Pa_per_kg: np.ndarray
    torque_motored_Nm: np.ndarray
    torque_comb_Nm_per_kg: np.ndarray
    j_osc_kg_m2: np.ndarray
    dj_osc_kg_m2: np.ndarray
    work_motored_J: float
    work_comb_J_per_kg: float
    fuel_ref_kg: float
    p_crankcase_Pa: float
    _coef: np.ndarray = dataclasses.field(repr=False)  # (n_grid - 1, 16) spline coefficients
    _dtheta: float = dataclasses.field(repr=False)

    def __post_init__(self):
        object.__setattr__(self, "_inv_dtheta", 1.0 / self._dtheta)
        object.__setattr__(self, "_n_seg", self._coef.shape[0])

    def pressure_Pa(self, theta, fuel_kg):
        """Cylinder pressure p(theta; m_f) [Pa], theta in any cycle (periodic in 4 pi)."""
        th = np.mod(np.asarray(theta, dtype=float) - THETA0, CYCLE) + THETA0
        return np.interp(th, self.theta, self.p_motored_Pa) + fuel_kg * np.interp(
            th, self.theta, self.p_comb_Pa_per_kg
        )

    def evaluate(self, theta):
        """Spline values (torque_motored, torque_comb_per_kg, j_osc, dj_osc) at crank angles `theta`.

        Periodic in 4 pi; works on arrays of any shape, returns a (..., 4) array in that order.
        """
        u = np.mod(np.asarray(theta, dtype=float) - THETA0, CYCLE) * self._inv_dtheta
        i = np.minimum(u.astype(np.intp), self._n_seg - 1)
        s = ((u - i) * self._dtheta)[..., None]
        c = self._coef[i]  # (..., 16): powers 3, 2, 1, 0 of the four tables
        return ((c[..., 0:4] * s + c[..., 4:8]) * s + c[..., 8:12]) * s + c[..., 12:16]


def cylinder_tables(e: EngineData, load: float, n_grid: int = 14401) -> CylinderTables:
    """Build the cycle tables of one cylinder at `load` (fraction of rated power).

    The charge and exhaust pressures follow the load (EngineData); the reference fuel is
    the fuel that gives the indicated work needed for `load` (brake power plus friction).
    The latest tables are kept per engine object, load and grid (their arrays read-only),
    so that the plant, the balancer's shaft correction and the sensitivity of one engine
    share one integration of the cycle (a few tenths of a second).
    """
    if not isinstance(load, (int, float)) or not isinstance(n_grid, int):
        return _build_tables(e, load, n_grid)  # refused there, with the field named
    return _cached_tables(e, float(load), n_grid)


@functools.lru_cache(maxsize=8)
def _cached_tables(e: EngineData, load: float, n_grid: int) -> CylinderTables:
    tables = _build_tables(e, load, n_grid)
    for f in dataclasses.fields(tables):
        v = getattr(tables, f.name)
        if isinstance(v, np.ndarray):
            v.setflags(write=False)
    return tables


def _build_tables(e: EngineData, load: float, n_grid: int) -> CylinderTables:
    if not (isinstance(load, (int, float)) and 0.0 < load <= 1.1):
        raise ModelError(f"load = {load!r}; expected a fraction of rated power in (0, 1.1]")
    if n_grid < 721:
        raise ModelError(f"n_grid = {n_grid}; expected at least 721 points per cycle")
    theta = np.linspace(THETA0, THETA0 + CYCLE, n_grid)
    p_int, p_exh = e.charge_pressure_Pa(load), e.exhaust_pressure_Pa(load)
    end = e.evo_rad + e.blowdown_rad
    closed = (theta >= e.ivc_rad) & (theta <= end)
    p_mot_c, p_b_c, p_r_c = _closed_traces(theta[closed], e, p_int)
    # blowdown: from EVO the cylinder pressure falls smoothly to the back pressure
    bd = np.clip((theta[closed] - e.evo_rad) / e.blowdown_rad, 0.0, 1.0)
    w = 0.5 + 0.5 * np.cos(math.pi * bd)
    p_mot = _gas_exchange(theta, p_exh, p_int)
    p_mot[closed] = p_exh + (p_mot_c - p_exh) * w
    p_b = p_mot.copy()
    p_b[closed] = p_exh + (p_b_c - p_exh) * w
    p_r = np.zeros_like(theta)
    p_r[closed] = p_r_c * w
    dv = volume_derivative(theta, e)
    work_b = _cycle_integral(theta, p_b * dv)
    work_r = _cycle_integral(theta, p_r * dv)
    # indicated work needed: brake work at `load` plus friction work, per cylinder per cycle
    w_target = load * e.rated_power_W / e.n_cyl * e.cycle_s + e.friction_torque_Nm * CYCLE
    fuel_ref = (w_target - work_b) / work_r
    if not fuel_ref > 0:
        raise ModelError(
            f"load = {load}: the motored cycle already gives {work_b:.0f} J; no fuel needed"
        )
    p_comb = (p_b - p_mot) / fuel_ref + p_r
    area = e.piston_area_m2
    lever = piston_lever(theta, e.crank_radius_m, e.lambda_rod)
    t_mot = (p_mot - e.crankcase_pressure_Pa) * area * lever
    t_comb = p_comb * area * lever
    j_osc = e.oscillating_mass_kg * lever**2
    dj_osc = (
        2.0
        * e.oscillating_mass_kg
        * lever
        * piston_lever_derivative(theta, e.crank_radius_m, e.lambda_rod)
    )
    values = np.stack([t_mot, t_comb, j_osc, dj_osc], axis=1)
    values[-1] = values[0]  # exact periodicity for the spline (the grid spans 4 pi)
    spline = CubicSpline(theta, values, bc_type="periodic")
    work = spline.integrate(THETA0, THETA0 + CYCLE)
    return CylinderTables(
        theta=theta,
        p_motored_Pa=p_mot,
        p_comb_Pa_per_kg=p_comb,
        torque_motored_Nm=t_mot,
        torque_comb_Nm_per_kg=t_comb,
        j_osc_kg_m2=j_osc,
        dj_osc_kg_m2=dj_osc,
        work_motored_J=float(work[0]),
        work_comb_J_per_kg=float(work[1]),
        fuel_ref_kg=float(fuel_ref),
        p_crankcase_Pa=e.crankcase_pressure_Pa,
        _coef=np.ascontiguousarray(spline.c.transpose(1, 0, 2).reshape(-1, 16)),
        _dtheta=float(theta[1] - theta[0]),
    )


def _cycle_integral(theta, y):
    """Trapezoidal integral over the tabulated cycle."""
    return float(np.trapezoid(y, theta))
