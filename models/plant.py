"""Torsional plant of eq. (1): engine shaft line, cylinder gas torques, generator on the grid.

Method (why it is fast in numpy)
--------------------------------
The state is the deviation x = phi - (w_s t + phi_grid0) of every mass from rigid
rotation with the grid, and its rate v. Written as

    J0 x'' + C x' + K x = f,    f = F(theta, v) - (J(theta) - J0) x''

with J0 the cycle-mean inertia, the left side is linear with constant coefficients and is
integrated exactly in modal coordinates (matrix exponential), with f held by the cubic
through four neighbouring internal steps (exact weights by Gauss-Legendre quadrature).
The right side holds everything nonlinear: cylinder gas torques (tabulated in crank
angle, linear in the fuel of the cycle, models/cylinder.py), friction, the oscillating
inertia J(theta) and its 1/2 J'(theta) phi'^2 term. With x'' = (F - C v - K x) / J(theta)
from eq. (1) itself, f = rho (F - K x - C v) + K x + C v, rho = J0 / J(theta). f is found
over a block of internal steps by fixed-point sweeps (waveform relaxation) vectorised
over the block: every mode obeys z_k = mu^k (z_0 + sum_{j<k} mu^{-j-1} w_j), one
cumulative sum per sweep. The first guess of a block is the modal trajectory one cycle
earlier (a cycle memory), shifted in time by the present crank lead over it (the gas
torques follow the crank angle), plus the free response of the remaining difference, so
a stationary run needs one sweep per block. Away from the remembered orbit (the ~40
cycles after a change of injection) the guess also carries the linearised response of the
nonlinear forcing to that difference (a matrix per block position, from sweeps on the
tangent equations, computed at the first such block): 1.2-1.5 sweeps per block instead
of 2.3-3 (4-5 just after the change). The start is the periodic solution (harmonic balance,
then two shooting corrections on the plant's own stepping).

Injection: each cylinder's fuel is latched once per cycle at BDC before compression
(nominal crank angle theta_n = -pi), where its combustion part is zero, so a change of u
acts from the next cycle on, like a real injector, and the true indicated work of a cycle
is exactly W_motored + m_f W_comb_per_kg. The work of a cycle is published when its
expansion stroke ends (theta_n = pi); the rest of the cycle does not depend on the fuel.

Co-simulation steps: `advance(h)` with h a multiple of the internal step solves blocks
of `block_s` ahead with the latest injection command and serves the following calls from
that block while the command for the latches still ahead in it is unchanged (otherwise
the block is solved again from the present, up to the next regular cut). Blocks are cut
at the same points of every cycle (multiples of block_s from its start), those of the
cycle memory: the one-sided hold at a block's ends then matches the remembered cycle, and
a stationary block converges in one sweep (with cuts drifting from cycle to cycle, e.g.
30 ms blocks before, the guess was off by that discretisation difference: ~3 sweeps).
Every output is the state at the present time; results depend on the call pattern only
through the discretisation error.

Angles follow docs/architecture.md: phi_f = 0 (mod 4 pi) is cylinder 1's firing TDC and
the run starts there (within 1e-6 rad), the flywheel turns 4 pi per cycle, generator angle
with the same zero. Speeds [rad/s].
"""

from __future__ import annotations

import bisect
import math

import numpy as np
import scipy.linalg
from scipy.interpolate import CubicSpline

from models.cylinder import CYCLE, THETA0, cylinder_tables, delivered_fuel_kg, injection_for_fuel_s
from models.engine_data import EngineData, load_engine
from models.errors import ModelError, SimulationError
from models.shaft import shaft_matrices

_NS = 1_000_000_000


_GL_NODE, _GL_WEIGHT = np.polynomial.legendre.leggauss(24)
_GL_NODE, _GL_WEIGHT = 0.5 * (_GL_NODE + 1.0), 0.5 * _GL_WEIGHT


def nominal_injection_and_gain(engine: EngineData, tables) -> tuple[np.ndarray, float]:
    """Injections with ideal injectors that give the load of `tables` (cylinder_tables),
    u_nominal [s] (n_cyl,), and the diagonal sensitivity of an ideal injector for eq. (17),
    a = dE_n/du_n = k W_comb [J/s] (k delivery rate [kg/s], W_comb work per kg of fuel [J/kg])."""
    u_nominal_s = np.full(engine.n_cyl, float(injection_for_fuel_s(tables.fuel_ref_kg, engine)))
    return u_nominal_s, float(engine.injector_rate_kg_s * tables.work_comb_J_per_kg)


def _hold_weights(x, nodes):
    """Weights b_s of the exact step z(1) = mu z(0) + dt sum_s b_s g(nodes_s) for an input g that is
    the Lagrange polynomial through `nodes` (in steps, the step runs from 0 to 1).

    b_s = int_0^1 exp(x (1 - sigma)) L_s(sigma) d sigma, x = lambda dt (complex, per mode), by
    Gauss-Legendre quadrature (exact to rounding for |x| of a few). Returns (len(nodes), modes).
    """
    nodes = np.asarray(nodes, dtype=float)
    basis = np.ones((nodes.size, _GL_NODE.size))
    for s, ns in enumerate(nodes):
        for r, nr in enumerate(nodes):
            if r != s:
                basis[s] *= (_GL_NODE - nr) / (ns - nr)
    kernel = np.exp(np.outer(1.0 - _GL_NODE, x)) * _GL_WEIGHT[:, None]  # (quadrature, modes)
    return basis @ kernel


def _shift_in_time(f, tau, dt):
    """f <- f + tau df/dt in place, for samples f (time, ...) dt apart; df/dt as ``np.gradient``
    (central differences inside, one-sided at the ends)."""
    a = tau / dt
    first, last = a * (f[1] - f[0]), a * (f[-1] - f[-2])
    f[1:-1] += (0.5 * a) * (f[2:] - f[:-2])
    f[0] += first
    f[-1] += last


class _Block:
    """Solution over internal steps t0 + k dt, k = 0..m, and the events inside it."""

    __slots__ = (
        "t0_ns",
        "dt",
        "m",
        "z",
        "y_out",
        "fuel_cmd",
        "latch_k",
        "event_k",
        "fuel_seg",
        "work_seg",
        "power_start",
        "power_new",
        "boundary_k",
        "energy_start",
        "cum",
        "energy_at_boundary",
        "mem_idx",
    )


class _Layout:
    """What a block needs that depends only on its position in the cycle, its steps and phi_grid0:
    event indices (`Plant._event_index`), the latches and reports passed at each distinct event
    index (rows), the table positions of the nominal crank angles and the cycle-memory indices."""

    __slots__ = (
        "latch_k",
        "report_k",
        "latch_in",
        "event_k",
        "latched",
        "reported",
        "ubase",
        "mem_idx",
        "gathered",
    )


class Plant:
    """Engine-generator plant stepped from t to t + h with given injection durations.

    Parameters
    ----------
    engine : EngineData or name of a shipped engine
    load : fraction of rated power in (0, 1.1]; sets charge pressure and `u_nominal_s`
    injector_gain, injector_offset_kg : per-cylinder injector errors (n_cyl,), delivered
        fuel m_f = gain k (u - u_dead) + offset; ideal (1, 0) when None
    step_s : internal step [s]; a call advance(h) with h not a multiple of it uses
        max(4, ceil(h / step_s)) equal steps, without look-ahead or cycle memory (slower);
        the cycle memory also needs a cycle that is a whole number of steps (750 rpm: yes)
    block_s : span solved by one set of fixed-point sweeps (and looked ahead) [s], at most a
        quarter cycle. Blocks are laid out from the start of each cycle (the last one of a
        cycle may be shorter), so that every cycle is cut at the same points as the cycle
        memory it is guessed from: a stationary block then converges in one sweep
    tol_speed : convergence of the sweeps, largest change of any crank speed [rad/s]
    max_sweeps : sweeps per block before a SimulationError
    n_grid : crank-angle grid points per cycle of the cylinder tables
    periodic_start : start on the periodic solution (harmonic balance) rather than at
        the static twist only, so that a run is stationary from the first cycle
    """

    def __init__(
        self,
        engine: EngineData | str,
        load: float,
        injector_gain=None,
        injector_offset_kg=None,
        *,
        step_s: float = 2.5e-4,
        block_s: float = 0.04,
        tol_speed: float = 1e-7,
        max_sweeps: int = 40,
        n_grid: int = 14401,
        periodic_start: bool = True,
    ):
        e = load_engine(engine) if isinstance(engine, str) else engine
        if not isinstance(e, EngineData):
            raise ModelError(f"engine = {engine!r}; expected EngineData or a shipped engine name")
        self.engine = e
        self.load = load
        nc, n = e.n_cyl, e.n_mass
        self.gain = self._per_cylinder("injector_gain", injector_gain, 1.0, positive=True)
        self.offset_kg = self._per_cylinder(
            "injector_offset_kg", injector_offset_kg, 0.0, positive=False
        )
        if not (1e-6 <= step_s <= 1e-3):
            raise ModelError(f"step_s = {step_s!r}; expected 1e-6 <= step_s <= 1e-3 s")
        if not (step_s <= block_s <= 0.25 * e.cycle_s):
            raise ModelError(
                f"block_s = {block_s!r}; expected step_s <= block_s <= a quarter cycle ({0.25 * e.cycle_s:.4f} s)"
            )
        if not (tol_speed > 0 and max_sweeps >= 2):
            raise ModelError(
                f"tol_speed = {tol_speed!r}, max_sweeps = {max_sweeps!r}; expected > 0 and >= 2"
            )
        self.step_s, self.block_s, self.tol_speed, self.max_sweeps = (
            step_s,
            block_s,
            tol_speed,
            max_sweeps,
        )
        self._step_ns = int(round(step_s * _NS))
        self._h_last, self._h_ns = None, 0  # the last step of `advance` and it in ns
        self._block_steps = max(1, int(block_s / step_s + 1e-9))
        self.tables = tab = cylinder_tables(e, load, n_grid)
        self.u_nominal_s = nominal_injection_and_gain(e, tab)[0]
        self.w_s = w_s = e.omega_rad_s
        self._cranks = cr = np.array(e.crank_index)
        self._tdc = e.tdc_rad
        self._fric = e.friction_torque_Nm
        # ---- linear part, modal coordinates: one mode of each complex-conjugate pair (weight 2)
        sm = shaft_matrices(e)
        self.matrices = sm
        A = np.block(
            [[np.zeros((n, n)), np.eye(n)], [-sm.K / sm.J[:, None], -sm.C / sm.J[:, None]]]
        )
        lam, V = scipy.linalg.eig(A)
        if np.linalg.cond(V) > 1e8:
            raise ModelError(
                f"{e.source}: shaft state matrix is nearly defective (cond(V) = {np.linalg.cond(V):.1e})"
            )
        upper, real = lam.imag > 0, lam.imag == 0
        if upper.sum() != (lam.imag < 0).sum():
            raise ModelError(f"{e.source}: shaft eigenvalues are not in conjugate pairs")
        sel = upper | real
        Vinv = np.linalg.inv(V)
        self._lam = lam[sel]
        self._V = V[:, sel] * np.where(real[sel], 1.0, 2.0)  # s = Re(V z) over the kept modes
        self._Vinv = Vinv[sel]
        B = np.zeros((2 * n, nc))
        B[n + cr, np.arange(nc)] = 1.0 / sm.J[cr]
        Wc = self._Vinv @ B
        g, fw = e.generator_index, e.flywheel_index
        kc = np.hstack([sm.K[cr], sm.C[cr]])
        # rows read per sweep: crank x, crank v, (K x + C v) at the cranks, generator x and v,
        # flywheel x and v (these four are the outputs read every communication step), grid torque.
        # Arrays are time-major, (step, row); complex products as real matrix products on the
        # interleaved (re, im) view: g = f @ W (complex g), y = Re(z @ R^T) = z.view(float) @ Rr.
        grid = e.grid_stiffness_Nm_rad * self._V[g] + e.grid_damping_Nms_rad * self._V[n + g]
        R = np.vstack(
            [self._V[cr], self._V[n + cr], kc @ self._V, self._V[[g, n + g, fw, n + fw]], grid]
        )
        self._Rr = np.empty((2 * R.shape[1], R.shape[0]))
        self._Rr[0::2], self._Rr[1::2] = R.real.T, -R.imag.T
        self._Rr_q = np.ascontiguousarray(self._Rr[:, : 3 * nc])  # the sweep's unknowns
        self._Rr_out = np.ascontiguousarray(self._Rr[:, 3 * nc : 3 * nc + 4])  # xg, vg, xf, vf
        self._r_mean = self._Rr[:, :nc].mean(axis=1)  # mean crank deviation
        self._W = np.empty((nc, 2 * Wc.shape[0]))
        self._W[:, 0::2], self._W[:, 1::2] = Wc.real.T, Wc.imag.T
        self._disc = {}
        self._grid_K, self._grid_C = e.grid_stiffness_Nm_rad, e.grid_damping_Nms_rad
        self._seg_k, self._seg_c = e.stiffness_Nm_rad, e.damping_Nms_rad
        # ---- tables in crank angle, shared by the cylinders: T_mot - friction - 1/2 J' w_s^2,
        #      T_comb per kg, J', J_osc; cubic coefficients on the unit interval of each segment,
        #      layout (power 3..0, table, segment), padded periodically so that no modulo is
        #      needed inside a block. Segments last: the gathered rows of each power and table
        #      are contiguous over the block's points, so that every Horner operation is one
        #      long loop (with the 4 x 4 innermost it was a thousand short ones)
        th = tab.theta
        dth = float(th[1] - th[0])
        self._inv_dth = 1.0 / dth
        ns = th.size - 1
        self._pad_lo = pad_lo = 0.5  # [rad] room for crank deviations
        lo = int(math.ceil(pad_lo / dth))
        hi = int(math.ceil((w_s * block_s + pad_lo) / dth)) + 1
        wrap = np.arange(-lo, ns + hi) % ns
        self._u_lo = lo
        self._j0_c = sm.J[cr]
        self._j_rot_c = e.inertia_kg_m2[cr]

        def coefs(values):
            values = np.append(values[:-1], values[0])  # exactly periodic, as in the tables
            c = (
                CubicSpline(th, values, bc_type="periodic").c
                * (dth ** np.arange(3, -1, -1))[:, None]
            )
            return c.T[wrap]  # (segments, 4)

        self._coef = np.ascontiguousarray(
            np.stack(
                [
                    coefs(tab.torque_motored_Nm - self._fric - 0.5 * w_s**2 * tab.dj_osc_kg_m2),
                    coefs(tab.torque_comb_Nm_per_kg),
                    coefs(tab.dj_osc_kg_m2),
                    coefs(tab.j_osc_kg_m2),
                ]
            ).transpose(2, 0, 1)
        )
        self._coef.setflags(write=False)
        # nominal crank angles of the fuel latch (-pi) and the work report (pi) in flywheel angle
        self._event_angle = np.vstack([self._tdc - math.pi, self._tdc + math.pi])
        # ---- cycle memory of the crank trajectories: the first guess of the sweeps
        cycle_ns = e.cycle_s * _NS
        self._n_mem = int(round(cycle_ns / self._step_ns))
        self._mem_aligned = abs(self._n_mem * self._step_ns - cycle_ns) < 1e-3
        self._mem = np.zeros((self._n_mem, self._lam.size), dtype=complex)
        self._mem_ok = np.zeros(self._n_mem, dtype=bool)
        self._mem_full = False
        self._layouts = {}
        self._sens = None  # block position -> `_sensitivity`; None: not used (the start)
        # ---- operating point
        self._t_ns = 0
        self.fuel_kg = delivered_fuel_kg(self.u_nominal_s, e, self.gain, self.offset_kg)
        self._phi0 = 0.0
        x0, v0 = self._initial_state(periodic_start)
        self._phi0 = -x0[e.flywheel_index]  # phi_grid0: phi_f(0) = 0
        self._restart(self._Vinv @ np.concatenate([x0, v0]))
        if periodic_start:
            # shooting on the plant's own stepping: z(0) <- z(0) + (z(T) - z(0)) / (1 - mu(T)) per mode,
            # so that the discrete solution starts on its periodic orbit (phi_f(0) stays within ~1e-6 rad)
            mu_t = np.exp(self._lam * e.cycle_s)
            for _ in range(2):
                z_init = self._z.copy()
                self.advance(e.cycle_s, self.u_nominal_s)
                self._restart(z_init + (self._z - z_init) / (1.0 - mu_t))
        self._sens = {}

    def _restart(self, z):
        """Set the state at t = 0 with the nominal fuel latched in every cylinder."""
        e, tab = self.engine, self.tables
        self._t_ns = 0
        self._z = z
        self._s = self._out = None
        self._u_key, self._fuel_cmd = None, None
        self.fuel_kg = delivered_fuel_kg(self.u_nominal_s, e, self.gain, self.offset_kg)
        self.indicated_work_J = tab.work_motored_J + self.fuel_kg * tab.work_comb_J_per_kg
        self.mean_power_W = float(
            np.sum(self.indicated_work_J) / e.cycle_s - e.n_cyl * self._fric * CYCLE / e.cycle_s
        )
        self._cycle_energy_J = 0.0  # grid energy since the start of the current cycle
        self._blk = None  # block being served and the present index in it
        self._k = 0
        self.last_sweeps = 0

    # ------------------------------------------------------------ setup helpers
    def _per_cylinder(self, field, value, default, positive):
        nc = self.engine.n_cyl
        if value is None:
            return np.full(nc, default)
        a = np.asarray(value, dtype=float)
        if a.shape != (nc,):
            raise ModelError(
                f"{field} has shape {a.shape}; expected ({nc},), one value per cylinder"
            )
        bad = ~np.isfinite(a) | ((a <= 0) if positive else False)
        if np.any(bad):
            i = int(np.argmax(bad))
            raise ModelError(
                f"{field}[{i + 1}] = {float(a[i])!r}; expected a {'positive ' if positive else ''}finite value"
            )
        return a.copy()

    def _forcing(self, u, v_c, kxc, fuel, jacobian=False, gathered=None):
        """Right side f = rho (F - K x - C v) + K x + C v at the cranks, rho = J0 / J(theta).

        u : table position of each crank angle (segments of the padded tables), (..., n_cyl)
        fuel : fuel of the cycle of each cylinder (n_cyl,) [kg]
        jacobian : return instead the derivatives (df/dx_c [N m/rad], df/dv_c [N m s/rad], df/dkxc)
        gathered : a list [segments, coefficients] kept between calls (the same u shape) whose
            table rows are reused where the segment is unchanged (a stationary cycle hits the
            same segments as the one before: the gather is most of the cost); updated
        """
        i = u.astype(np.intp)
        s = u - i
        try:
            if gathered is not None and gathered[0] is not None:
                c = gathered[1]  # (power, table) + u.shape
                moved = i != gathered[0]
                if moved.any():
                    c[:, :, moved] = np.take(self._coef, i[moved], axis=2)
                    gathered[0] = i
            else:
                c = np.take(self._coef, i, axis=2)
                if gathered is not None:
                    gathered[:] = i, c
        except IndexError:
            raise SimulationError(
                f"t = {self.t:.6f} s: a crank angle left the tabulated range "
                f"(crank deviation beyond {self._pad_lo} rad)"
            ) from None
        v = c[0] * s  # Horner, in place: (table,) + u.shape
        v += c[1]
        v *= s
        v += c[2]
        v *= s
        v += c[3]
        F = v[0] + fuel * v[1] - v[2] * v_c * (self.w_s + 0.5 * v_c)
        rho = self._j0_c / (self._j_rot_c + v[3])
        if not jacobian:
            return rho * (F - kxc) + kxc
        dv = ((3.0 * c[0] * s + 2.0 * c[1]) * s + c[2]) * self._inv_dth  # per rad
        F_x = dv[0] + fuel * dv[1] - dv[2] * v_c * (self.w_s + 0.5 * v_c)
        rho_x = -rho * dv[3] / (self._j_rot_c + v[3])
        return rho_x * (F - kxc) + rho * F_x, -rho * v[2] * (self.w_s + v_c), 1.0 - rho

    def _table_position(self, theta):
        """Table position u of crank angles `theta` (..., n_cyl) [rad] for `_forcing`."""
        return np.mod(theta - THETA0, CYCLE) * self._inv_dth + self._u_lo

    def _initial_state(self, periodic):
        """Static twist under the mean torque, plus (if `periodic`) the periodic response by harmonic balance."""
        e, sm = self.engine, self.matrices
        n = e.n_mass
        c = self._cranks
        mean_t = (
            self.tables.work_motored_J + self.fuel_kg * self.tables.work_comb_J_per_kg
        ) / CYCLE - self._fric
        f0 = np.zeros(n)
        f0[c] = mean_t
        x_static = np.linalg.solve(sm.K, f0)
        if not periodic:
            return x_static, np.zeros(n)
        nh = 4096
        t = np.arange(nh) * (e.cycle_s / nh)
        w = 2 * np.pi * np.fft.rfftfreq(nh, e.cycle_s / nh)
        H = -(w[:, None, None] ** 2) * np.diag(sm.J) + 1j * w[:, None, None] * sm.C + sm.K
        x = np.repeat(x_static[:, None], nh, axis=1)
        v = np.zeros((n, nh))
        for _ in range(5):
            theta = (self.w_s * t)[:, None] - self._tdc + (x[c] - x[e.flywheel_index, 0]).T
            f = np.zeros((n, nh))
            f[c] = self._forcing(
                self._table_position(theta), v[c].T, (sm.K[c] @ x + sm.C[c] @ v).T, self.fuel_kg
            ).T
            X = np.linalg.solve(H, np.fft.rfft(f, axis=1).T[:, :, None])[:, :, 0].T
            x = np.fft.irfft(X, nh, axis=1)
            v = np.fft.irfft(1j * w * X, nh, axis=1)
        nm = self._n_mem
        if self._mem_aligned and nm % 2 == 0 and nm < nh:  # fill the cycle memory
            Xm = X[:, : nm // 2 + 1] * (nm / nh)
            xm, vm = (
                np.fft.irfft(Xm, nm, axis=1),
                np.fft.irfft(1j * w[: nm // 2 + 1] * Xm, nm, axis=1),
            )
            self._mem[:] = np.vstack([xm, vm]).T @ self._Vinv.T
            self._mem_ok[:] = True
            self._mem_full = True
        return x[:, 0], v[:, 0]

    def _discretisation(self, dt, m):
        """Cached exact discretisation of m steps of dt: mu^k (k = 1..m), the hold groups and k dt.

        The right side f is held by the cubic through four neighbouring points (one-sided at
        the block ends; linear for blocks of fewer than 4 steps). A group is (first row, last
        row + 1, first point offset, weights (points, rows, modes)) with the factor
        mu^-(j+1) of the cumulative-sum recursion folded in.
        """
        key = (dt, m)
        d = self._disc.get(key)
        if d is None:
            x = self._lam * dt
            k = np.arange(m + 1)
            P = np.exp(np.outer(k, x))
            if np.max(np.abs(P[-1])) < 1e-12:
                raise ModelError(
                    f"block of {m} steps of {dt:.3e} s is too long for the fastest decaying mode; "
                    "reduce block_s"
                )
            Q = dt * np.exp(-np.outer(k[1:], x))  # (m, modes), row j for step j -> j + 1
            if m >= 4:
                stencils = [
                    (0, 1, 0, (0, 1, 2, 3)),
                    (1, m - 1, -1, (-1, 0, 1, 2)),
                    (m - 1, m, -2, (-2, -1, 0, 1)),
                ]
            else:
                stencils = [(0, m, 0, (0, 1))]
            groups = []
            for r0, r1, off, nodes in stencils:
                b = _hold_weights(x, nodes)
                groups.append((r0, r1, r0 + off, b[:, None, :] * Q[None, r0:r1]))
            d = (P[1:], groups, dt * k)
            if len(self._disc) > 64:
                self._disc.clear()
            self._disc[key] = d
        return d

    # ------------------------------------------------------------ stepping
    def advance(self, h: float, u_s) -> None:
        """Advance the plant from t to t + h [s] with injection durations `u_s` (n_cyl,) [s].

        The command applies to the fuel latches in (t, t + h]. Raises ModelError for bad h
        or u, SimulationError (with the simulated time and the quantity) if the state becomes
        non-finite, diverges or the sweeps do not converge.
        """
        e = self.engine
        u = np.asarray(u_s, dtype=float)
        key = (u.shape, u.tobytes())
        if key == self._u_key:  # same command as the last call: already checked
            fuel_cmd = self._fuel_cmd
        else:
            if u.shape != (e.n_cyl,):
                raise ModelError(
                    f"u_s has shape {u.shape}; expected ({e.n_cyl},), one injection duration per cylinder"
                )
            if not (np.all(u >= e.u_min_s) and np.all(u <= e.u_max_s)):  # also catches NaN
                i = int(np.argmax(~((u >= e.u_min_s) & (u <= e.u_max_s))))
                raise ModelError(
                    f"u_s[{i + 1}] = {float(u[i])!r} s; expected {e.u_min_s} <= u <= {e.u_max_s} s (engine data)"
                )
            fuel_cmd = delivered_fuel_kg(u, e, self.gain, self.offset_kg)
            self._u_key, self._fuel_cmd = key, fuel_cmd
        if h == self._h_last:  # the same step as the last call
            h_ns = self._h_ns
        else:
            h_ns = int(round(h * _NS)) if math.isfinite(h) else 0
            if h_ns <= 0:
                raise ModelError(f"h = {h!r}; expected a positive step [s]")
            self._h_last, self._h_ns = h, h_ns
        if h_ns % self._step_ns == 0:
            steps = h_ns // self._step_ns
            dt = self._step_ns / _NS
            while steps:
                blk, k = self._blk, self._k
                if blk is None or blk.dt != dt or k == blk.m or self._stale(blk, k, fuel_cmd):
                    self._blk = blk = self._solve(
                        self._present(), dt, self._next_block_steps(), fuel_cmd
                    )
                    self._k = k = 0
                take = min(steps, blk.m - k)
                self._k = k + take
                self._t_ns += take * self._step_ns
                steps -= take
        else:
            n_steps = max(4, math.ceil(h_ns / self._step_ns))  # at least the cubic hold's 4 steps
            dt = h_ns / n_steps / _NS
            t_start, done = self._t_ns, 0
            while done < n_steps:
                m = min(self._block_steps, n_steps - done)
                self._blk = self._solve(self._present(), dt, m, fuel_cmd)
                self._k = m
                done += m
                self._t_ns = t_start + round(done * h_ns / n_steps)
            self._t_ns = t_start + h_ns
        self._publish()

    def _stale(self, blk, k, fuel_cmd):
        """True if a latch still ahead in the block was solved with another command."""
        if fuel_cmd is blk.fuel_cmd:
            return False
        ahead = blk.latch_k > k
        return bool(ahead.any()) and bool(np.any(blk.fuel_cmd[ahead] != fuel_cmd[ahead]))

    def _next_block_steps(self):
        """Steps of the next block of internal steps: to the next multiple of block_s from the
        start of the cycle (the cycle memory's cut points), unless that is under 4 steps."""
        m = self._block_steps
        if self._mem_aligned and self._t_ns % self._step_ns == 0:
            pos = (self._t_ns // self._step_ns) % self._n_mem
            rest = min(m - pos % m, self._n_mem - pos)
            if rest >= min(4, m):
                return rest
        return m

    def _present(self):
        """(t [ns], z, fuel, work, mean power, cycle energy) now: the start of a new block."""
        if self._blk is not None:
            self._publish()
        return (
            self._t_ns,
            self._z,
            self.fuel_kg,
            self.indicated_work_J,
            self.mean_power_W,
            self._cycle_energy_J,
        )

    def _publish(self):
        """Set the visible state from the block at the present index."""
        blk, k = self._blk, self._k
        self._z = blk.z[k]
        self._s = self._out = None
        j = bisect.bisect_right(blk.event_k, k)
        self.fuel_kg, self.indicated_work_J = blk.fuel_seg[j], blk.work_seg[j]
        if k >= blk.boundary_k:
            self.mean_power_W = blk.power_new
            self._cycle_energy_J = blk.cum[k] - blk.energy_at_boundary
        else:
            self.mean_power_W = blk.power_start
            self._cycle_energy_J = blk.energy_start + blk.cum[k]

    def _event_index(self, t0, dt, m):
        """Grid indices (1..m) of the first point at or after each cylinder's fuel latch (row 0) and
        work report (row 1) in (t0, t0 + m dt], from nominal crank angles; m + 1 where none."""
        wait = np.mod(self._event_angle - self.w_s * t0, CYCLE) / self.w_s  # time to the next event
        k = np.ceil(wait / dt - 1e-9)
        return np.where((wait > 0) & (k <= m), np.maximum(k, 1), m + 1).astype(np.intp)

    def _layout(self, t0_ns, dt, m):
        """The `_Layout` of a block of m steps of dt from t0_ns: cached by position in the cycle
        when the cycle memory applies (computed at that position in the first cycle, so that
        it does not depend on the history), else computed."""
        aligned = (
            self._mem_aligned and round(dt * _NS) == self._step_ns and t0_ns % self._step_ns == 0
        )
        if aligned:
            pos = (t0_ns // self._step_ns) % self._n_mem
            key = (pos, m, self._phi0)
            lay = self._layouts.get(key)
            if lay is not None:
                return lay
            t0_ns = pos * self._step_ns
        t0 = t0_ns / _NS
        lay = _Layout()
        lay.latch_k, lay.report_k = self._event_index(t0, dt, m)
        lay.latch_in = lay.latch_k <= m
        lay.event_k = sorted(set(lay.latch_k.tolist() + lay.report_k.tolist()) - {m + 1})
        passed = np.array(lay.event_k, dtype=np.intp)[:, None]
        lay.latched, lay.reported = lay.latch_k <= passed, lay.report_k <= passed
        # table position of the nominal crank angles plus phi_grid0; the sweep adds x_c
        th0 = np.mod(self.w_s * t0 - self._tdc - THETA0, CYCLE) + self._phi0
        lay.ubase = (th0 + self.w_s * (dt * np.arange(m + 1))[:, None]) * self._inv_dth + self._u_lo
        lay.mem_idx = np.arange(pos, pos + m + 1) % self._n_mem if aligned else None
        # the table rows of the last sweep at this position, for the regular blocks of the cycle
        # only (a few per cycle; a block after a command change starts anywhere)
        lay.gathered = (
            [None, None]
            if aligned and pos % self._block_steps == 0 and m == self._block_steps
            else None
        )
        if aligned:
            if len(self._layouts) > 256:
                self._layouts.clear()
            self._layouts[key] = lay
        return lay

    def _solve(self, present, dt, m, fuel_cmd):
        """Solve one block of m steps of dt from the present state with command `fuel_cmd`."""
        t0_ns, z0, fuel_start, work_start, power_start, energy_start = present
        t0 = t0_ns / _NS
        old = self._blk
        if old is not None and old.mem_idx is not None:
            # retire the block served so far into the cycle memory; the present point itself
            # stays as it was one cycle ago, the reference of the next guess
            done = old.mem_idx[: self._k]
            self._mem[done] = old.z[: self._k]
            if not self._mem_full:
                self._mem_ok[done] = True
                self._mem_full = bool(self._mem_ok.all())
        e, nc = self.engine, self.engine.n_cyl
        P1, groups, tk = self._discretisation(dt, m)
        lay = self._layout(t0_ns, dt, m)
        blk = _Block()
        blk.t0_ns, blk.dt, blk.m = t0_ns, dt, m
        blk.fuel_cmd, blk.latch_k, blk.event_k = fuel_cmd, lay.latch_k, lay.event_k
        blk.power_start, blk.energy_start = power_start, energy_start
        fuel = np.where(lay.latch_in, fuel_cmd, fuel_start)
        tab = self.tables
        work_block = tab.work_motored_J + fuel * tab.work_comb_J_per_kg
        # fuel and work after each distinct event index of the block (index 0: before any)
        blk.fuel_seg, blk.work_seg = [fuel_start], [work_start]
        if lay.event_k:
            blk.fuel_seg += list(np.where(lay.latched, fuel, fuel_start))
            blk.work_seg += list(np.where(lay.reported, work_block, work_start))
        Rr = self._Rr
        if not np.isfinite(z0).all():
            self._fail(
                np.array([t0]), (z0.view(float) @ Rr)[None, :], "state at the start of the step"
            )
        ubase = lay.ubase
        inv = self._inv_dth
        # first guess: the modal trajectory one cycle earlier plus the free response of the
        # present difference from it (exact for the linear part); else constant speeds
        nc3 = 3 * nc
        mem_idx = lay.mem_idx
        z = np.empty((m + 1, z0.size), dtype=complex)
        z[0] = z0
        zf = z.view(float)
        if mem_idx is not None and (self._mem_full or self._mem_ok[mem_idx].all()):
            self._memory_guess(z, mem_idx, dt, P1)
            # away from the remembered orbit (after a change of injection), add the linearised
            # response of the nonlinear forcing to the difference d: ~2 sweeps fewer per block
            d = (z0 - self._mem[mem_idx[0]]).view(float)
            if (
                self._sens is not None
                and mem_idx[0] % self._block_steps == 0
                and np.abs(d).max() > 1e-6
            ):
                key = (int(mem_idx[0]), m, self._phi0)
                S = self._sens.get(key)
                if S is None:
                    if len(self._sens) > 64:
                        self._sens.clear()
                    S = self._sens[key] = self._sensitivity(
                        mem_idx, dt, P1, groups, ubase, fuel, t0 + tk
                    )
                z[1:].view(float).reshape(-1)[:] += S @ d
            q = zf @ self._Rr_q
        else:
            y0 = z0.view(float) @ Rr
            q = np.repeat(y0[None, :nc3], m + 1, axis=0)
            q[:, :nc] += tk[:, None] * y0[nc : 2 * nc]

        def forcing(q):
            return self._forcing(
                ubase + q[..., :nc] * inv,
                q[..., nc : 2 * nc],
                q[..., 2 * nc :],
                fuel,
                gathered=lay.gathered,
            )

        y, sweep = self._converge(z, q, forcing, P1, groups, self.tol_speed, t0 + tk)
        v_c = y[:, nc : 2 * nc]
        self.last_sweeps = sweep
        if np.abs(v_c).max() > 0.2 * self.w_s:
            self._fail(t0 + tk, y, "crank speed deviation")
        blk.z = z
        blk.y_out = y[:, nc3 : nc3 + 4]
        blk.mem_idx = mem_idx
        # energy into the grid (trapezoid over the block) and the cycle mean power
        p_grid = y[:, nc3 + 4] * (self.w_s + y[:, nc3 + 1])
        cum = np.empty(m + 1)
        cum[0] = 0.0
        np.cumsum(p_grid[1:] + p_grid[:-1], out=cum[1:])
        cum *= 0.5 * dt
        blk.cum = cum.tolist()
        cyc = e.cycle_s
        t1 = t0 + tk[-1]
        j0, j1 = math.floor(t0 / cyc + 1e-12), math.floor(t1 / cyc + 1e-12)
        if j1 > j0:
            tb = j1 * cyc
            at_b = float(np.interp(tb, t0 + tk, cum))
            blk.boundary_k = min(m, max(1, math.ceil((tb - t0) / dt - 1e-9)))
            blk.power_new = (energy_start + at_b) / cyc
            blk.energy_at_boundary = at_b
        else:
            blk.boundary_k, blk.power_new, blk.energy_at_boundary = m + 1, power_start, 0.0
        return blk

    def _memory_guess(self, z, mem_idx, dt, P1):
        """z[1:] <- the cycle memory at `mem_idx`, shifted in time by the present crank lead over
        it, plus the free response of the present difference z[0] - memory."""
        # the gas torques follow the crank angle: shift the past by the time the cranks
        # are ahead of it now, tau = mean crank deviation / w_s (first order in tau)
        z0 = z[0]
        past = self._mem[mem_idx]
        tau = float((z0 - past[0]).view(float) @ self._r_mean) / self.w_s
        _shift_in_time(past, tau, dt)
        np.multiply(P1, z0 - past[0], out=z[1:])
        z[1:] += past[1:]

    def _sensitivity(self, mem_idx, dt, P1, groups, ubase, fuel, t):
        """Derivative S of (solution - `_memory_guess`) over a block with respect to the start's
        difference d = z0 - memory (real view), linearised about the memory's trajectory: the
        sweeps on the tangent equations, all 2 x modes columns at once. Returns (m * 2 modes, 2 modes)."""
        nc = self.engine.n_cyl
        past = self._mem[mem_idx]
        m, nd = mem_idx.size - 1, 2 * past.shape[1]
        q = past.view(float) @ self._Rr_q
        f_x, f_v, f_k = self._forcing(
            ubase + q[:, :nc] * self._inv_dth,
            q[:, nc : 2 * nc],
            q[:, 2 * nc :],
            fuel,
            jacobian=True,
        )
        # the guess is affine in d: its derivative from unit steps of d
        z = np.empty((nd + 1, m + 1, past.shape[1]), dtype=complex)
        z[:, 0] = past[0]
        z[1:, 0].view(float)[:, :] += np.eye(nd)
        for zj in z:
            self._memory_guess(zj, mem_idx, dt, P1)
        dz = z[1:] - z[0]
        guess = dz[:, 1:].copy()

        def tangent(dq):
            return f_x * dq[..., :nc] + f_v * dq[..., nc : 2 * nc] + f_k * dq[..., 2 * nc :]

        # to 3e-3 [rad/s per unit of d]: the correction only has to bring the guess near, the
        # accuracy is that of the sweeps (tol_speed)
        self._converge(dz, dz.view(float) @ self._Rr_q, tangent, P1, groups, 3e-3, t, self._Rr_q)
        return (dz[:, 1:] - guess).view(float).reshape(nd, -1).T.copy()

    def _converge(self, z, q, forcing, P1, groups, tol, t, rows=None):
        """Fixed-point sweeps from z[..., 0, :] and the first guess q of the crank rows (time, row);
        z[..., 1:, :] <- the solution; leading axes of z and q are solved at once. Returns (y, sweeps),
        y the rows of `_Rr` (..., time, row)."""
        nc = self.engine.n_cyl
        nc3 = 3 * nc
        z0 = z[..., 0, :]
        zf = z.view(float)
        Rr = self._Rr if rows is None else rows
        hold = np.empty(z[..., 1:, :].shape, dtype=complex)
        W = self._W
        for sweep in range(1, self.max_sweeps + 1):  # noqa: B007 (returned after the loop)
            v_c = q[..., nc : 2 * nc]
            g = (forcing(q[..., :nc3]) @ W).view(complex)
            for r0, r1, p0, b in groups:
                n_rows = r1 - r0
                if n_rows == 1:
                    hold[..., r0, :] = (b[:, 0] * g[..., p0 : p0 + b.shape[0], :]).sum(axis=-2)
                    continue
                term = b[0] * g[..., p0 : p0 + n_rows, :]
                for s in range(1, b.shape[0]):
                    term += b[s] * g[..., p0 + s : p0 + s + n_rows, :]
                hold[..., r0:r1, :] = term
            hold[..., 0, :] += z0
            np.cumsum(hold, axis=-2, out=hold)  # z0 + sum_{j<k} hold_j
            np.multiply(P1, hold, out=z[..., 1:, :])
            y = zf @ Rr
            change = np.abs(y[..., nc : 2 * nc] - v_c).max()
            if change < tol:
                break
            if not math.isfinite(change):
                self._fail(t, np.abs(y).reshape(-1, *y.shape[-2:]).max(axis=0), "crank state")
            q = y
        else:
            raise SimulationError(
                f"t = {t[-1]:.6f} s: fixed-point sweeps on the crank speeds did not converge "
                f"(last change {change:.3e} rad/s > tol_speed {tol:.1e}) in {self.max_sweeps} sweeps"
            )
        return y, sweep

    def _fail(self, t, y, what):
        """Raise a SimulationError at the first time of `y` (time, row) that is not finite or too large."""
        bad = ~np.isfinite(y) | (np.abs(y) > 0.2 * self.w_s)
        k = int(np.argmax(bad.any(axis=1)))
        col = np.abs(np.where(np.isfinite(y[k]), y[k], np.inf))
        raise SimulationError(
            f"t = {t[k]:.6f} s: {what} is not finite or diverged (largest |value| {col.max():.3e})"
        )

    # ------------------------------------------------------------ outputs
    @property
    def t(self) -> float:
        """Simulated time [s]."""
        return self._t_ns / _NS

    @property
    def _state(self):
        """(x, v) now, computed once per step."""
        if self._s is None:
            s = (self._V @ self._z).real
            n = self.engine.n_mass
            self._s = (s[:n], s[n:])
        return self._s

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
    def shaft_outputs(self) -> tuple:
        """(flywheel_angle [rad], flywheel_speed [rad/s], generator_angle [rad], generator_speed
        [rad/s]) now, the outputs read every communication step: from the rows the block's
        sweeps already computed (`angles` / `speeds` at these masses up to rounding)."""
        if self._out is None:
            r = (
                self._blk.y_out[self._k]
                if self._blk is not None
                else self._z.view(float) @ self._Rr_out
            )
            xg, vg, xf, vf = r.tolist()
            base = self.w_s * (self._t_ns / _NS) + self._phi0
            self._out = (base + xf, self.w_s + vf, base + xg, self.w_s + vg)
        return self._out

    @property
    def flywheel_angle(self) -> float:
        return self.shaft_outputs[0]

    @property
    def flywheel_speed(self) -> float:
        return self.shaft_outputs[1]

    @property
    def generator_angle(self) -> float:
        return self.shaft_outputs[2]

    @property
    def generator_speed(self) -> float:
        return self.shaft_outputs[3]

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
        """Complete state (copies), for FMU get/set state; restoring it reproduces a run exactly."""
        x, v = self._state
        return {
            "t_ns": self._t_ns,
            "x": x.copy(),
            "v": v.copy(),
            "z": self._z.copy(),
            "fuel_kg": self.fuel_kg.copy(),
            "indicated_work_J": self.indicated_work_J.copy(),
            "mean_power_W": self.mean_power_W,
            "cycle_energy_J": self._cycle_energy_J,
            "phi_grid0": self._phi0,
            "block": self._blk,
            "block_index": self._k,
            "memory": self._mem.copy(),
            "memory_ok": self._mem_ok.copy(),
            "sensitivity": None if self._sens is None else dict(self._sens),
        }

    def set_state(self, s: dict) -> None:
        """Restore a state from `get_state` of a plant with the same engine and options.

        The modal state `z` is restored exactly when present; otherwise it is rebuilt from `x`, `v`.
        """
        n, nc = self.engine.n_mass, self.engine.n_cyl
        for key, size in (("x", n), ("v", n), ("fuel_kg", nc), ("indicated_work_J", nc)):
            if np.shape(s.get(key)) != (size,):
                raise ModelError(
                    f"state['{key}'] has shape {np.shape(s.get(key))}; expected ({size},)"
                )
        self._t_ns = int(s["t_ns"])
        z = s.get("z")
        self._z = (
            np.array(z, dtype=complex)
            if z is not None and np.shape(z) == self._z.shape
            else self._Vinv @ np.concatenate([s["x"], s["v"]])
        )
        self._s = self._out = None
        self.fuel_kg = np.array(s["fuel_kg"], dtype=float)
        self.indicated_work_J = np.array(s["indicated_work_J"], dtype=float)
        self.mean_power_W = float(s["mean_power_W"])
        self._cycle_energy_J = float(s["cycle_energy_J"])
        self._phi0 = float(s["phi_grid0"])
        # a block is never modified after it is solved, so it can be shared
        self._blk = s.get("block") if z is not None else None
        self._k = int(s.get("block_index", 0)) if self._blk is not None else 0
        if "memory" in s:
            self._mem[:] = s["memory"]
            self._mem_ok[:] = s["memory_ok"]
            self._mem_full = bool(self._mem_ok.all())
        if "sensitivity" in s:  # never modified once computed, so shared
            self._sens = None if s["sensitivity"] is None else dict(s["sensitivity"])
