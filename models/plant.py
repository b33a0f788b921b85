"""Torsional plant of eq. (1): engine shaft line, cylinder gas torques, generator on the grid.

Method (why it is fast in numpy)
--------------------------------
The state is the deviation x = phi - (w_s t + phi_grid0) of every mass from rigid
rotation with the grid, and its rate v. Written as

    J0 x'' + C x' + K x = f,    f = F(theta, v) - (J(theta) - J0) x''

with J0 the cycle-mean inertia, the left side is linear with constant coefficients and is
discretised exactly in modal coordinates (matrix exponential, first-order hold on f over
each internal step). The right side holds everything nonlinear: cylinder gas torques
(tabulated in crank angle, linear in the fuel of the cycle, models/cylinder.py),
friction, the oscillating inertia J(theta) and its 1/2 J'(theta) phi'^2 term. It is
handled over a block of internal steps by fixed-point sweeps (waveform relaxation),
vectorised over the block: in modal coordinates the exact recursion of every mode is
z_k = mu^k (z_0 + sum_{j<k} mu^{-j-1} w_j), one cumulative sum per sweep.

Injection: each cylinder's fuel is latched once per cycle at BDC before compression
(theta_n = -pi), where its combustion part is zero, so a change of u acts from the next
cycle on, like a real injector, and the true indicated work of a cycle is exactly
W_motored + m_f W_comb_per_kg. The work of a cycle is published when its expansion
stroke ends (theta_n = pi); the rest of the cycle does not depend on the fuel.

Angles follow docs/architecture.md: phi_f = 0 at t = 0 is cylinder 1's firing TDC, the
flywheel turns 4 pi per cycle, generator angle with the same zero. Speeds [rad/s].
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from models.cylinder import CYCLE, cylinder_tables, delivered_fuel_kg, injection_for_fuel_s
from models.engine_data import EngineData, load_engine
from models.errors import ModelError, SimulationError
from models.shaft import shaft_matrices

_NS = 1_000_000_000


def _phi12(x):
    """phi_1(x) = (e^x - 1)/x and phi_2(x) = (e^x - 1 - x)/x^2 for complex x, stable near 0."""
    small = np.abs(x) < 1e-3
    xs = np.where(small, 1.0, x)
    em1 = np.expm1(xs)
    p1 = np.where(small, 1 + x / 2 + x * x / 6 + x**3 / 24, em1 / xs)
    p2 = np.where(small, 0.5 + x / 6 + x * x / 24 + x**3 / 120, (em1 - xs) / (xs * xs))
    return p1, p2


class Plant:
    """Engine-generator plant stepped from t to t + h with given injection durations.

    Parameters
    ----------
    engine : EngineData or name of a shipped engine
    load : fraction of rated power in (0, 1.1]; sets charge pressure and `u_nominal_s`
    injector_gain, injector_offset_kg : per-cylinder injector errors (n_cyl,), delivered
        fuel m_f = gain k (u - u_dead) + offset; ideal (1, 0) when None
    step_s : internal step [s] (the step is h / ceil(h / step_s) inside `advance(h)`)
    block_s : longest span solved by one set of fixed-point sweeps [s]
    tol_speed : convergence of the sweeps, largest change of any speed [rad/s]
    max_sweeps : sweeps per block before a SimulationError
    n_grid : crank-angle grid points per cycle of the cylinder tables
    periodic_start : start on the periodic solution (harmonic balance) rather than at
        the static twist only, so that a run is stationary from the first cycle
    """

    def __init__(self, engine: EngineData | str, load: float, injector_gain=None, injector_offset_kg=None,
                 *, step_s: float = 1e-4, block_s: float = 0.01, tol_speed: float = 1e-9,
                 max_sweeps: int = 40, n_grid: int = 14401, periodic_start: bool = True):
        e = load_engine(engine) if isinstance(engine, str) else engine
        if not isinstance(e, EngineData):
            raise ModelError(f"engine = {engine!r}; expected EngineData or a shipped engine name")
        self.engine = e
        self.load = load
        nc, n = e.n_cyl, e.n_mass
        self.gain = self._per_cylinder("injector_gain", injector_gain, 1.0, positive=True)
        self.offset_kg = self._per_cylinder("injector_offset_kg", injector_offset_kg, 0.0, positive=False)
        if not (0 < step_s <= 1e-3):
            raise ModelError(f"step_s = {step_s!r}; expected 0 < step_s <= 1e-3 s")
        if not (step_s <= block_s <= 0.25 * e.cycle_s):
            raise ModelError(f"block_s = {block_s!r}; expected step_s <= block_s <= a quarter cycle ({0.25 * e.cycle_s:.4f} s)")
        if not (tol_speed > 0 and max_sweeps >= 2):
            raise ModelError(f"tol_speed = {tol_speed!r}, max_sweeps = {max_sweeps!r}; expected > 0 and >= 2")
        self.step_s, self.block_s, self.tol_speed, self.max_sweeps = step_s, block_s, tol_speed, max_sweeps
        self.tables = tab = cylinder_tables(e, load, n_grid)
        self.u_nominal_s = np.full(nc, float(injection_for_fuel_s(tab.fuel_ref_kg, e)))
        self.w_s = e.omega_rad_s
        self._cranks = np.array(e.crank_index)
        self._tdc = e.tdc_rad
        self._fric = e.friction_torque_Nm
        # ---- linear part in modal coordinates
        sm = shaft_matrices(e)
        self.matrices = sm
        self._j_rot_c = e.inertia_kg_m2[self._cranks][:, None]
        self._j0_c = sm.J[self._cranks][:, None]       # the J0 of the linear part (any J0 is exact if consistent)
        A = np.block([[np.zeros((n, n)), np.eye(n)], [-sm.K / sm.J[:, None], -sm.C / sm.J[:, None]]])
        lam, V = scipy.linalg.eig(A)
        if np.linalg.cond(V) > 1e8:
            raise ModelError(f"{e.source}: shaft state matrix is nearly defective (cond(V) = {np.linalg.cond(V):.1e})")
        self._lam, self._V = lam, V
        self._Vinv = np.linalg.inv(V)
        B = np.zeros((2 * n, nc))
        B[n + self._cranks, np.arange(nc)] = 1.0 / sm.J[self._cranks]
        self._Wc = self._Vinv @ B
        g = e.generator_index
        kc = np.hstack([sm.K[self._cranks], sm.C[self._cranks]])
        # rows read per sweep: crank x, crank v, (K x + C v) at the cranks, generator x, v
        self._R = np.vstack([V[self._cranks], V[n + self._cranks], kc @ V, V[[g, n + g]]])
        self._max_decay = float(np.max(-lam.real))
        self._disc = {}
        self._grid_K, self._grid_C = e.grid_stiffness_Nm_rad, e.grid_damping_Nms_rad
        seg_k, seg_c = e.stiffness_Nm_rad, e.damping_Nms_rad
        self._seg_k, self._seg_c = seg_k, seg_c
        # ---- operating point
        self._t_ns = 0
        self.fuel_kg = delivered_fuel_kg(self.u_nominal_s, e, self.gain, self.offset_kg)
        # cycle memory of the crank trajectories: the initial guess of the sweeps (see _block)
        self._n_mem = max(1, round(e.cycle_s / step_s))
        self._dt_mem = e.cycle_s / self._n_mem
        self._mem = np.zeros((3 * nc, self._n_mem))
        self._mem_ok = np.zeros(self._n_mem, dtype=bool)
        x0, v0 = self._initial_state(periodic_start)
        self._phi0 = -x0[e.flywheel_index]          # phi_grid0: phi_f(0) = 0
        self._z = self._Vinv @ np.concatenate([x0, v0])
        self.indicated_work_J = tab.work_motored_J + self.fuel_kg * tab.work_comb_J_per_kg
        self.mean_power_W = float(np.sum(self.indicated_work_J) / e.cycle_s - nc * self._fric * CYCLE / e.cycle_s)
        self._cycle_energy_J = 0.0        # grid energy since the start of the current cycle
        self.last_sweeps = 0

    # ------------------------------------------------------------ setup helpers
    def _per_cylinder(self, field, value, default, positive):
        nc = self.engine.n_cyl
        if value is None:
            return np.full(nc, default)
        a = np.asarray(value, dtype=float)
        if a.shape != (nc,):
            raise ModelError(f"{field} has shape {a.shape}; expected ({nc},), one value per cylinder")
        bad = ~np.isfinite(a) | ((a <= 0) if positive else False)
        if np.any(bad):
            i = int(np.argmax(bad))
            raise ModelError(f"{field}[{i + 1}] = {a[i]!r}; expected a {'positive ' if positive else ''}finite value")
        return a.copy()

    def _forcing(self, t, x_c, v_c, x_f0):
        """Right side f at the cranks for trajectories (n_cyl, m): gas, friction, inertia terms."""
        theta = self.w_s * t - self._tdc[:, None] - x_f0 + x_c
        tv = self.tables.evaluate(theta)
        tm, tcb, jo, djo = tv[..., 0], tv[..., 1], tv[..., 2], tv[..., 3]
        F = tm + self.fuel_kg[:, None] * tcb - self._fric - 0.5 * djo * (self.w_s + v_c) ** 2
        return F, jo

    def _initial_state(self, periodic):
        """Static twist under the mean torque, plus (if `periodic`) the periodic response by harmonic balance."""
        e, sm = self.engine, self.matrices
        n, nc = e.n_mass, e.n_cyl
        mean_t = (self.tables.work_motored_J + self.fuel_kg * self.tables.work_comb_J_per_kg) / CYCLE - self._fric
        f0 = np.zeros(n)
        f0[self._cranks] = mean_t
        x_static = np.linalg.solve(sm.K, f0)
        if not periodic:
            return x_static, np.zeros(n)
        nh = 4096
        t = np.arange(nh) * (e.cycle_s / nh)
        w = 2 * np.pi * np.fft.rfftfreq(nh, e.cycle_s / nh)
        H = -w[:, None, None] ** 2 * np.diag(sm.J) + 1j * w[:, None, None] * sm.C + sm.K
        x = np.repeat(x_static[:, None], nh, axis=1)
        v = np.zeros((n, nh))
        a = np.zeros((n, nh))
        c = self._cranks
        for _ in range(4):
            F, jo = self._forcing(t[None, :], x[c], v[c], x[e.flywheel_index, 0])
            f = np.zeros((n, nh))
            f[c] = F - (self._j_rot_c + jo - self._j0_c) * a[c]
            X = np.linalg.solve(H, np.fft.rfft(f, axis=1).T[:, :, None])[:, :, 0].T
            x = np.fft.irfft(X, nh, axis=1)
            v = np.fft.irfft(1j * w * X, nh, axis=1)
            a = np.fft.irfft(-w**2 * X, nh, axis=1)
        # resample the periodic solution onto the cycle memory
        nm = self._n_mem
        if nm % 2 == 0 and nm < nh:
            Xm = X[:, : nm // 2 + 1] * (nm / nh)
            xm, vm = np.fft.irfft(Xm, nm, axis=1), np.fft.irfft(1j * w[: nm // 2 + 1] * Xm, nm, axis=1)
            self._mem[:] = np.vstack([xm[c], vm[c], sm.K[c] @ xm + sm.C[c] @ vm])
            self._mem_ok[:] = True
        return x[:, 0], v[:, 0]

    def _discretisation(self, dt, m):
        """Cached (P, Q, beta0, beta1) for m internal steps of dt: mu^k, mu^-(j+1) and first-order-hold weights."""
        key = (round(dt * 1e15), m)
        d = self._disc.get(key)
        if d is None:
            x = self._lam * dt
            p1, p2 = _phi12(x)
            k = np.arange(m + 1)
            P = np.exp(np.outer(x, k))
            Q = np.exp(-np.outer(x, k[1:]))
            d = (P, Q, (dt * (p1 - p2))[:, None], (dt * p2)[:, None], dt * k)
            self._disc[key] = d
        return d

    # ------------------------------------------------------------ stepping
    def advance(self, h: float, u_s) -> None:
        """Advance the plant from t to t + h [s] with injection durations `u_s` (n_cyl,) [s].

        Raises ModelError for bad h or u, SimulationError (with the simulated time and the
        quantity) if the state becomes non-finite, diverges or the sweeps do not converge.
        """
        e = self.engine
        u = np.asarray(u_s, dtype=float)
        if u.shape != (e.n_cyl,):
            raise ModelError(f"u_s has shape {u.shape}; expected ({e.n_cyl},), one injection duration per cylinder")
        bad = ~np.isfinite(u) | (u < e.u_min_s) | (u > e.u_max_s)
        if bad.any():
            i = int(np.argmax(bad))
            raise ModelError(f"u_s[{i + 1}] = {float(u[i])!r} s; expected {e.u_min_s} <= u <= {e.u_max_s} s (engine data)")
        h_ns = int(round(h * _NS))
        if not (h_ns > 0 and math.isfinite(h)):
            raise ModelError(f"h = {h!r}; expected a positive step [s]")
        fuel_cmd = delivered_fuel_kg(u, e, self.gain, self.offset_kg)
        n_steps = max(1, math.ceil(h_ns / (self.step_s * _NS) - 1e-9))
        dt = h_ns / n_steps / _NS
        per_block = max(1, min(n_steps, int(self.block_s / dt + 1e-9)))
        done = 0
        while done < n_steps:
            m = min(per_block, n_steps - done)
            t0 = (self._t_ns + round(done * h_ns / n_steps)) / _NS
            self._block(t0, dt, m, fuel_cmd)
            done += m
        self._t_ns += h_ns

    def _block(self, t0, dt, m, fuel_cmd):
        e = self.engine
        nc = e.n_cyl
        P, Q, b0, b1, tk = self._discretisation(dt, m)
        t = t0 + tk
        t1 = t[-1]
        # fuel latch at theta_n = -pi and work report at theta_n = pi (nominal angles w_s t - tdc)
        th0 = self.w_s * t0 - self._tdc
        th1 = self.w_s * t1 - self._tdc
        latch = np.floor((th1 + math.pi) / CYCLE) > np.floor((th0 + math.pi) / CYCLE)
        report = np.floor((th1 - math.pi) / CYCLE) > np.floor((th0 - math.pi) / CYCLE)
        if latch.any():
            self.fuel_kg = np.where(latch, fuel_cmd, self.fuel_kg)
        z0 = self._z
        R = self._R
        y = (R @ z0).real
        if not np.isfinite(y).all():
            self._fail(t[:1], y[:, None], "state at the start of the step")
        # initial guess: the trajectory one cycle earlier (cycle memory), shifted to the
        # present start, where the memory is aligned and filled; else constant speeds
        i0, di = t0 / self._dt_mem, dt / self._dt_mem
        mem_idx = None
        if abs(i0 - round(i0)) < 1e-6 and abs(di - round(di)) < 1e-9:
            mem_idx = (round(i0) + round(di) * np.arange(m + 1)) % self._n_mem
        if mem_idx is not None and self._mem_ok[mem_idx].all():
            guess = self._mem[:, mem_idx]
            guess += (y[:3 * nc] - guess[:, 0])[:, None]
            x_c, v_c, kxc = guess[:nc], guess[nc:2 * nc], guess[2 * nc:]
        else:
            x_c = y[:nc, None] + y[nc:2 * nc, None] * tk
            v_c = np.repeat(y[nc:2 * nc, None], m + 1, axis=1)
            kxc = np.repeat(y[2 * nc:3 * nc, None], m + 1, axis=1)
        x_f0 = -self._phi0
        vel_prev = v_c
        z = np.empty((z0.size, m + 1), dtype=complex)
        z[:, 0] = z0
        for sweep in range(1, self.max_sweeps + 1):
            F, jo = self._forcing(t, x_c, v_c, x_f0)
            r = (jo + self._j_rot_c - self._j0_c) / (jo + self._j_rot_c)
            f = F - r * (F - kxc)
            g = self._Wc @ f
            w = b0 * g[:, :-1] + b1 * g[:, 1:]
            z[:, 1:] = P[:, 1:] * (z0[:, None] + np.cumsum(Q * w, axis=1))
            y = (R @ z).real
            x_c, v_c, kxc = y[:nc], y[nc:2 * nc], y[2 * nc:3 * nc]
            change = np.max(np.abs(v_c - vel_prev))
            if not math.isfinite(change):
                self._fail(t, y, "state")
            if change < self.tol_speed:
                break
            vel_prev = v_c
        else:
            raise SimulationError(f"t = {t1:.6f} s: fixed-point sweeps on the crank speeds did not converge "
                                  f"(last change {change:.3e} rad/s > tol_speed {self.tol_speed:.1e}) in {self.max_sweeps} sweeps")
        self.last_sweeps = sweep
        self._z = z[:, -1].copy()
        if mem_idx is not None:
            self._mem[:, mem_idx] = y[:3 * nc]
            self._mem_ok[mem_idx] = True
        vmax = np.max(np.abs(v_c))
        if vmax > 0.2 * self.w_s:
            self._fail(t, y, "speed deviation")
        # energy into the grid (trapezoid over the block) and the cycle mean power
        xg, vg = y[3 * nc], y[3 * nc + 1]
        p_grid = (self._grid_K * xg + self._grid_C * vg) * (self.w_s + vg)
        cum = np.concatenate(([0.0], np.cumsum(0.5 * (p_grid[1:] + p_grid[:-1]) * dt)))
        cyc = e.cycle_s
        k0, k1 = math.floor(t0 / cyc + 1e-12), math.floor(t1 / cyc + 1e-12)
        if k1 > k0:
            tb = k1 * cyc
            at_b = float(np.interp(tb, t, cum))
            self.mean_power_W = (self._cycle_energy_J + at_b) / cyc
            self._cycle_energy_J = cum[-1] - at_b
        else:
            self._cycle_energy_J += cum[-1]
        if report.any():
            tab = self.tables
            self.indicated_work_J = np.where(report, tab.work_motored_J + self.fuel_kg * tab.work_comb_J_per_kg,
                                             self.indicated_work_J)

    def _fail(self, t, y, what):
        bad = ~np.isfinite(y) | (np.abs(y) > 0.2 * self.w_s)
        k = int(np.argmax(bad.any(axis=0)))
        raise SimulationError(f"t = {t[k]:.6f} s: {what} is not finite or diverged (largest |value| "
                              f"{np.nanmax(np.abs(np.where(np.isfinite(y), y, np.inf)[:, k])):.3e})")

    # ------------------------------------------------------------ outputs
    @property
    def t(self) -> float:
        """Simulated time [s]."""
        return self._t_ns / _NS

    @property
    def _state(self):
        s = (self._V @ self._z).real
        n = self.engine.n_mass
        return s[:n], s[n:]

    @property
    def angles(self) -> np.ndarray:
        """Absolute angle of every mass [rad] (shaft order, flange first)."""
        x, _ = self._state
        return self.w_s * self.t + self._phi0 + x

    @property
    def speeds(self) -> np.ndarray:
        """Speed of every mass [rad/s]."""
        return self.w_s + self._state[1]

    @property
    def flywheel_angle(self) -> float:
        return float(self.angles[self.engine.flywheel_index])

    @property
    def flywheel_speed(self) -> float:
        return float(self.speeds[self.engine.flywheel_index])

    @property
    def generator_angle(self) -> float:
        return float(self.angles[self.engine.generator_index])

    @property
    def generator_speed(self) -> float:
        return float(self.speeds[self.engine.generator_index])

    @property
    def shaft_torque_Nm(self) -> np.ndarray:
        """Torque carried by each spring-damper from mass i to mass i + 1 (n_mass - 1) [N m], positive driving the generator."""
        x, v = self._state
        return self._seg_k * (x[:-1] - x[1:]) + self._seg_c * (v[:-1] - v[1:])

    @property
    def grid_torque_Nm(self) -> float:
        """Electromagnetic torque taken by the grid, K_e (phi_g - w_s t - phi_grid0) + c_e (w_g - w_s) [N m]."""
        x, v = self._state
        g = self.engine.generator_index
        return float(self._grid_K * x[g] + self._grid_C * v[g])

    @property
    def crank_angles(self) -> np.ndarray:
        """Local crank angle theta_n of each cylinder (0 = firing TDC, growing) [rad]."""
        return self.angles[self._cranks] - self._tdc

    @property
    def cylinder_torque_Nm(self) -> np.ndarray:
        """Gas torque (p - p_crankcase) A ds/dtheta of each cylinder now [N m]."""
        tv = self.tables.evaluate(self.crank_angles)
        return tv[:, 0] + self.fuel_kg * tv[:, 1]

    def get_state(self) -> dict:
        """Complete state (copies), for FMU get/set state."""
        x, v = self._state
        return {"t_ns": self._t_ns, "x": x, "v": v, "z": self._z.copy(), "fuel_kg": self.fuel_kg.copy(),
                "indicated_work_J": self.indicated_work_J.copy(), "mean_power_W": self.mean_power_W,
                "cycle_energy_J": self._cycle_energy_J, "phi_grid0": self._phi0,
                "memory": self._mem.copy(), "memory_ok": self._mem_ok.copy()}

    def set_state(self, s: dict) -> None:
        """Restore a state from `get_state` of a plant with the same engine.

        The modal state `z` is restored exactly when present; otherwise it is rebuilt from `x`, `v`.
        """
        n, nc = self.engine.n_mass, self.engine.n_cyl
        for key, size in (("x", n), ("v", n), ("fuel_kg", nc), ("indicated_work_J", nc)):
            if np.shape(s.get(key)) != (size,):
                raise ModelError(f"state['{key}'] has shape {np.shape(s.get(key))}; expected ({size},)")
        self._t_ns = int(s["t_ns"])
        z = s.get("z")
        self._z = (np.array(z, dtype=complex) if z is not None and np.shape(z) == self._z.shape
                   else self._Vinv @ np.concatenate([s["x"], s["v"]]))
        self.fuel_kg = np.array(s["fuel_kg"], dtype=float)
        self.indicated_work_J = np.array(s["indicated_work_J"], dtype=float)
        self.mean_power_W = float(s["mean_power_W"])
        self._cycle_energy_J = float(s["cycle_energy_J"])
        self._phi0 = float(s["phi_grid0"])
        self._mem[:] = s["memory"]
        self._mem_ok[:] = s["memory_ok"]
