"""Streaming power balancer: stages 1 to 6 of the algorithm of section 3, event by event.

The balancer is fed the encoder events of each communication step and returns the
injection durations u [s]. It runs a state machine driven by the cam (cycle) events:

``settling``  wait ``settle_cycles`` whole cycles after a change of u (steady operation);
``measuring`` collect events over ``average_cycles`` whole cycles (cam event to cam event);
``updating``  the step in which the window closed: the work E(k) is estimated and, unless
              this was the last iteration, u(k+1) = u(k) + du is applied (eq. (14));
``done``      after E(n_iterations) has been measured; u stays as it is.

With a ``quality`` configuration (models.data_quality.QualityConfig) a closed window is
checked first: bad sensor data (stuck timer, missing ticks, noise, tooth spacing) or
operation that was not steady (the work changed between the window's halves) discard it.
The injections are then held, the balancer goes back to ``settling`` and measures E(k)
again; each discarded window is recorded in ``discarded`` as (k, start [s], end [s], reason).
With it, a cylinder that does not respond to its injection step (fuel cut, a failed
injector: models.data_quality.unresponsive) or that an injection limit held is marked in
``saturated``; from then on it is held and the others are balanced among themselves and
make up the total work of the first measurement (models.data_quality.step_around).

What is equalised is chosen by ``BalancerConfig.estimate``: "corrected" (the default)
balances the cylinders' work reconstructed from the flywheel estimate through the shaft
model (models.shaft_correction, eq. (C2)); "flywheel" balances the paper's estimate of
eq. (4) as it is, whose crank-to-flywheel bias a flexible crankshaft then drives into the
cylinders. ``E_J`` and ``E_history_J`` hold the balanced quantity, ``E_flywheel_history_J``
the flywheel estimate of eq. (4) in both cases.

E(0) is the initial measurement; ``iteration`` is the index k of the measurement under
way (it is also the number of updates applied); it stays at n_iterations when done.
All state lives in plain attributes (numpy arrays and numbers) and ``get_state`` /
``set_state`` copy it, so that an FMU wrapper can save and restore it. The balancer is
deterministic: the same events give the same u.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from models.balancing import (
    check_mu,
    gain_diagonal,
    gain_full,
    limit_step,
    order_step,
    update_step,
)
from models.data_quality import step_around, unresponsive, window_problems
from models.errors import ModelError
from models.sensors import CHANNELS as _CHANNELS
from models.sensors import Events
from models.shaft_correction import ESTIMATES

STATES = ("settling", "measuring", "updating", "done")
_CAM = _CHANNELS.index("cam_s")
LAWS = ("diagonal", "full", "orders")


@dataclass(frozen=True, eq=False)
class BalancerConfig:
    """Parameters of the streaming balancer.

    law : "diagonal" (eq. (17), K = -(mu/a) I), "full" (eq. (14), K = -mu A^-1) or
        "orders" (frequency-domain: drive the low torque orders to their targets, decoupled).
    estimate : "corrected" (default): the laws act on the cylinder work corrected for the
        crank-to-flywheel transfer, eq. (C2) of models.shaft_correction, with the gains
        from dW/du (A, a_J_per_s are then not needed) and, for "orders", the targets the
        orders of identical cylinders on this shaft; "flywheel": the paper's method, the
        laws act on the flywheel estimate of eq. (4), targets zero.
    correction : models.shaft_correction.ShaftCorrection for "corrected"; None = computed
        from the engine data when the Balancer is built (about a second), at ``load``.
    load : operating point of that computation (fraction of rated power); None = the load
        at which ideal injectors need the mean of u0 (models.shaft_correction.load_for_injection).
    mu : step length in (0, 2).
    A : (N, N) sensitivity dE/du [J/s]; required by "full" and "orders" (for the
        decoupling gradient 1^T A); for "diagonal" its mean diagonal gives a.
    a_J_per_s : diagonal sensitivity for "diagonal" when A is not given [J/s].
    S_orders : (n_o, N) complex sensitivity of the torque orders to u [N m/s] ("orders").
    orders : the torque orders (multiples of 0.5) that "orders" drives to zero;
        WorkEstimate.torque_orders holds M_hat(k) by harmonic k = 2 x order (models.orders).
    n_iterations : number of updates (E(0) .. E(n_iterations) are measured).
    settle_cycles : whole cycles to wait after each change of u, >= 0.
    average_cycles : whole cycles averaged per measurement, >= 1. The default 120 is set by
        the timer quantisation: a 167 kHz timer 30 ppm fast drifts 0.80 counts per cycle
        against the grid-locked cycle, near 4/5, and 40 cycles leave E_n a 0.3 % of E_bar
        noise floor; 120 cycles fill the count (0.03 %, studies/noise_floor.py).
    close_margin : fraction of a cycle to keep collecting after the closing cam event, so
        that the tick at cylinder 1's TDC that ends the window is included.
    u_min_s, u_max_s : physical injection range [s] (scalars or (N,)).
    estimator : the estimator configuration handed to the estimate function.
    """

    law: str = "diagonal"
    estimate: str = "corrected"
    correction: object = None
    load: float | None = None
    mu: float = 1.0
    A: np.ndarray | None = None
    a_J_per_s: float | None = None
    S_orders: np.ndarray | None = None
    orders: tuple[float, ...] = ()
    n_iterations: int = 4
    settle_cycles: int = 3  # defaults chosen from measurements: studies/balancer_defaults.py
    average_cycles: int = 120  # and studies/noise_floor.py
    close_margin: float = 0.25
    u_min_s: float | np.ndarray = 0.0
    u_max_s: float | np.ndarray = np.inf
    estimator: object = None

    def __post_init__(self):
        if self.law not in LAWS:
            raise ModelError(f"law: must be one of {LAWS}, got {self.law!r}")
        if self.estimate not in ESTIMATES:
            raise ModelError(f"estimate: must be one of {ESTIMATES}, got {self.estimate!r}")
        check_mu(self.mu)
        for name, lo in (("n_iterations", 0), ("settle_cycles", 0), ("average_cycles", 1)):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < lo:
                raise ModelError(f"{name}: must be an integer >= {lo}, got {v!r}")
        if not (0.0 < self.close_margin < 1.0):
            raise ModelError(f"close_margin: must lie in (0, 1) cycles, got {self.close_margin}")
        if self.load is not None and not (0.0 < self.load <= 1.1):
            raise ModelError(f"load: must lie in (0, 1.1] of rated power, got {self.load!r}")
        flywheel = self.estimate == "flywheel"
        if flywheel and self.law in ("full", "orders") and self.A is None:
            raise ModelError(f"A: law {self.law!r} needs the sensitivity matrix A")
        if flywheel and self.law == "diagonal" and self.A is None and self.a_J_per_s is None:
            raise ModelError("a_J_per_s: law 'diagonal' needs a_J_per_s or A")
        if self.law == "orders":
            if self.S_orders is None or not self.orders:
                raise ModelError(
                    "S_orders, orders: law 'orders' needs the order sensitivity "
                    "and the list of orders"
                )
            if np.shape(self.S_orders)[0] != len(self.orders):
                raise ModelError(
                    f"S_orders: has {np.shape(self.S_orders)[0]} rows; expected "
                    f"{len(self.orders)} (one per order in `orders`)"
                )
            harmonic_index(self.orders, np.iinfo(np.int32).max)

    def gain(self, n: int, A=None) -> np.ndarray:
        """The gain matrix K of eq. (14) for the time-domain laws; `A` overrides config.A
        (the corrected estimate's dW/du)."""
        A = self.A if A is None else A
        if self.law == "full":
            return gain_full(A, self.mu)
        a = self.a_J_per_s if self.a_J_per_s is not None else float(np.mean(np.diag(A)))
        return gain_diagonal(a, n, self.mu)

    def work_gradient(self, n: int, A=None) -> np.ndarray:
        """g = 1^T A: the sensitivity of the total work to u [J/s] (decoupling condition)."""
        A = self.A if A is None else A
        if A is not None:
            return np.asarray(A, dtype=float).sum(axis=0)
        return np.full(n, float(self.a_J_per_s))


def harmonic_index(orders, available: int) -> np.ndarray:
    """Harmonic numbers k = 2 x order of the engine orders ``orders``, checked against the
    number of harmonics ``available`` in a WorkEstimate.torque_orders array."""
    k = np.rint(2.0 * np.asarray(orders, dtype=float)).astype(int)
    if np.any(np.abs(2.0 * np.asarray(orders, dtype=float) - k) > 1e-9) or np.any(k < 1):
        raise ModelError(f"orders: must be positive multiples of 0.5, got {orders}")
    if np.any(k >= available):
        raise ModelError(
            f"orders: order {k.max() / 2} is above the highest estimated order "
            f"{(available - 1) / 2}"
        )
    return k


def _empty_buffers() -> dict:
    """Per channel an empty buffer of the window's event times (C doubles)."""
    return {c: array("d") for c in _CHANNELS}


class Balancer:
    """Streaming power balancer (see the module docstring for the state machine).

    Parameters
    ----------
    engine : EngineData (n_cyl is used here; the whole object goes to the estimator).
    config : BalancerConfig.
    u0 : (N,) initial injection durations [s].
    estimate : callable(events, engine, estimator_config) -> WorkEstimate with ``E_J`` and
        ``torque_orders`` (M_hat(k), k = 0..K, see models.orders); defaults to
        models.estimator.estimate_work.
    quality : models.data_quality.QualityConfig or None (no check): discard windows of bad
        data or non-steady operation (see the module docstring).
    """

    def __init__(
        self, engine, config: BalancerConfig, u0, estimate: Callable | None = None, quality=None
    ):
        self.engine = engine
        self.config = config
        n = int(engine.n_cyl)
        u0 = np.asarray(u0, dtype=float)
        if u0.shape != (n,) or not np.all(np.isfinite(u0)):
            raise ModelError(
                f"u0: has shape {u0.shape} or non-finite values; expected ({n},) finite"
            )
        if np.any(u0 < config.u_min_s) or np.any(u0 > config.u_max_s):
            raise ModelError(
                f"u0: {u0} [s] lies outside the injection range "
                f"[{config.u_min_s}, {config.u_max_s}] s"
            )
        if estimate is None:
            from models.estimator import estimate_work as estimate  # scipy, as above
        self._estimate = estimate
        self.quality = quality
        self.correction = None
        A = None
        if config.estimate == "corrected":
            self.correction = config.correction
            if self.correction is None:
                from models.shaft_correction import load_for_injection, shaft_correction

                load = config.load if config.load is not None else load_for_injection(engine, u0)
                self.correction = shaft_correction(engine, load, config.estimator)
            if self.correction.E0_J.shape != (n,):
                raise ModelError(
                    f"correction: holds {self.correction.E0_J.shape[0]} cylinders; expected {n}"
                )
            # a given A is dE/du of the flywheel estimate, eq. (15) (e.g. measured on a vendor
            # plant in its command's units): that of the corrected estimate is M^-1 A, by (C1)
            A = (
                self.correction.A_true_J_per_s
                if config.A is None
                else self.correction.M_inv @ np.asarray(config.A, dtype=float)
            )
        self._K = config.gain(n, A) if config.law != "orders" else None
        self._g = config.work_gradient(n, A)
        self._targets = None
        if config.law == "orders" and self.correction is not None:
            self._targets = self.correction.order_targets(
                harmonic_index(config.orders, self.correction.torque_orders0_Nm.size)
            )
        n_rec = config.n_iterations + 1
        # ---- state (plain attributes)
        self.n_cyl = n
        self.u = u0.copy()
        self.state = "settling"
        self.iteration = 0
        self.cycles = 0  # cam events counted in the current phase
        self.window_start_s = np.nan  # cam event that opened the measurement window
        self.close_at_s = np.nan  # time after which the window is closed
        self.last_cam_s = np.nan
        self.cycle_period_s = np.nan
        self.E_J = np.full(n, np.nan)  # latest estimate
        self.E_history_J = np.full((n_rec, n), np.nan)
        self.E_flywheel_history_J = np.full((n_rec, n), np.nan)  # eq. (4) as estimated
        self.u_history_s = np.full((n_rec, n), np.nan)
        self.u_history_s[0] = u0
        self.window_s = np.full((n_rec, 2), np.nan)  # (start, end) of each measurement window
        self.bound_history = np.zeros((n_rec, n), dtype=bool)
        self.step_scale = np.ones(n_rec)
        self.torque_orders = np.zeros((n_rec, 0), dtype=complex)  # M_hat(k) per measurement
        self.t_last_s = -np.inf
        self.discarded: list = []  # (k, start [s], end [s], reason) per discarded window
        self.saturated = np.zeros(n, dtype=bool)  # held: no response or at a limit
        self.saturated_history = np.zeros((n_rec, n), dtype=bool)  # by update k
        self._buf = _empty_buffers()

    # ------------------------------------------------------------------ state save/restore
    _SCALARS = (
        "state",
        "iteration",
        "cycles",
        "window_start_s",
        "close_at_s",
        "last_cam_s",
        "cycle_period_s",
        "t_last_s",
    )
    _ARRAYS = (
        "u",
        "E_J",
        "E_history_J",
        "E_flywheel_history_J",
        "u_history_s",
        "window_s",
        "bound_history",
        "step_scale",
        "torque_orders",
        "saturated",
        "saturated_history",
    )

    def get_state(self) -> dict:
        """A deep copy of the complete controller state (numbers and numpy arrays)."""
        s = {k: getattr(self, k) for k in self._SCALARS}
        s.update({k: getattr(self, k).copy() for k in self._ARRAYS})
        s.update({"buf_" + c: self._window_times(c) for c in _CHANNELS})
        s["discarded"] = list(self.discarded)
        return s

    def set_state(self, s: dict) -> None:
        """Restore a state returned by get_state."""
        if s.get("state") not in STATES:
            raise ModelError(f"state: must be one of {STATES}, got {s.get('state')!r}")
        for k in self._SCALARS:
            setattr(self, k, s[k])
        for k in self._ARRAYS:
            setattr(self, k, np.array(s[k], copy=True))
        self._buf = {
            c: array("d", np.asarray(s["buf_" + c], dtype=float).tobytes()) for c in _CHANNELS
        }
        self.discarded = list(s.get("discarded", ()))

    # ------------------------------------------------------------------ streaming
    def update(self, t: float, events) -> np.ndarray:
        """Consume the events of (t_prev, t] and return the injections u [s] to apply next."""
        self.update_times(t, [getattr(events, c) for c in _CHANNELS])
        return self.u.copy()

    def update_times(self, t: float, times) -> None:
        """`update` from the four channels' event times (sequences in CHANNELS order) and
        without returning u (a caller that reads ``u`` itself: the FMU)."""
        t = float(t)
        if not t > self.t_last_s:
            raise ModelError(
                f"t: update at t = {t!r} s after t = {self.t_last_s!r} s; "
                "time must increase from call to call"
            )
        self.t_last_s = t
        if self.state == "updating":
            self.state = "settling"
        if self.state == "done":
            return
        cams = times[_CAM]
        if len(cams):
            for tc in np.sort(np.asarray(cams, dtype=float)):
                if self.state == "measuring" and tc > self.close_at_s:
                    self._collect(times, self.window_start_s, self.close_at_s)
                    self._close_window()
                self._on_cam(tc)
        if self.state == "measuring":
            close = self.close_at_s
            self._collect(times, self.window_start_s, close if math.isfinite(close) else math.inf)
            if t >= close:
                self._close_window()

    def _on_cam(self, tc: float) -> None:
        if np.isfinite(self.last_cam_s):
            self.cycle_period_s = tc - self.last_cam_s
        self.last_cam_s = tc
        self.cycles += 1
        if self.state == "settling" and self.cycles > self.config.settle_cycles:
            # the first cam event after a change ends a partial cycle: > settle_cycles
            # events mean settle_cycles whole cycles have passed
            self.state = "measuring"
            self.cycles = 0
            self.window_start_s = tc
            self._buf = _empty_buffers()
        elif self.state == "measuring" and self.cycles == self.config.average_cycles:
            self.close_at_s = tc + self.config.close_margin * self.cycle_period_s

    def _collect(self, times, t_lo: float, t_hi: float) -> None:
        """Keep the event times in [t_lo, t_hi], appended to the channels' buffers of C
        doubles (no growing numpy copy per step, no Python float kept per event)."""
        for buf, x in zip(self._buf.values(), times):
            if len(x):
                buf.extend([v for v in x if t_lo <= v <= t_hi])

    def _window_times(self, channel: str) -> np.ndarray:
        """The event times collected so far in the window on ``channel`` (a new array)."""
        return np.array(self._buf[channel], dtype=float)

    def _close_window(self) -> None:
        k = self.iteration
        window = Events(*(self._window_times(c) for c in _CHANNELS))
        if self.quality is not None and self._discard_if_unfit(k, window):
            return
        est = self._estimate(window, self.engine, self.config.estimator)
        E = np.asarray(est.E_J, dtype=float)
        if E.shape != (self.n_cyl,) or not np.all(np.isfinite(E)):
            raise ModelError(f"E_J: estimator returned {E!r}; expected {self.n_cyl} finite values")
        self.E_flywheel_history_J[k] = E
        E = self.balanced_estimate(E)
        self.E_J = E.copy()
        self.E_history_J[k] = E
        self.window_s[k] = (self.window_start_s, self.close_at_s)
        M = np.asarray(est.torque_orders, dtype=complex)
        if self.torque_orders.shape[1] != M.size:
            self.torque_orders = np.full((self.E_history_J.shape[0], M.size), np.nan + 0j)
        self.torque_orders[k] = M
        self._buf = _empty_buffers()
        self.cycles = 0
        self.close_at_s = np.nan
        if k == self.config.n_iterations:
            self.state = "done"  # E(n_iterations) measured: no further update
            return
        self.state = "updating"
        du = self._proposed_step(E, est)
        if self.quality is not None:
            du = self._around_saturated(k, E, du)
        lim = limit_step(self.u, du, self.config.u_min_s, self.config.u_max_s, self._g)
        self.u = self.u + lim.du
        self.iteration = k + 1
        self.u_history_s[k + 1] = self.u
        self.bound_history[k + 1] = lim.bound
        self.step_scale[k + 1] = lim.scale
        if self.quality is not None:
            self.saturated |= lim.bound
            self.saturated_history[k + 1] = self.saturated

    def _around_saturated(self, k: int, E, du) -> np.ndarray:
        """Mark cylinders that did not respond to the last step; step around the saturated."""
        if k >= 1:
            self.saturated |= unresponsive(
                self.E_history_J[k - 1],
                E,
                self.u_history_s[k] - self.u_history_s[k - 1],
                self._g,
                self.quality,
            )
        if not self.saturated.any():
            return du
        return step_around(du, self.saturated, self._g, self.E_history_J[0].sum() - E.sum())

    def _discard_if_unfit(self, k: int, window) -> bool:
        """Check the window (models.data_quality); if unfit, record it, hold u and settle again."""
        from models.estimator import EstimatorConfig  # scipy (~0.35 s): not at CLI start-up

        estimator = (
            self.config.estimator if self.config.estimator is not None else EstimatorConfig()
        )
        problems = window_problems(
            window, self.engine, estimator, self._estimate, self.quality, self.config.close_margin
        )
        if not problems:
            return False
        self.discarded.append(
            (k, float(self.window_start_s), float(self.close_at_s), "; ".join(problems))
        )
        self._buf = _empty_buffers()
        self.cycles = 0
        self.close_at_s = np.nan
        self.state = "settling"
        return True

    def balanced_estimate(self, E_flywheel_J) -> np.ndarray:
        """What the laws equalise, from the flywheel estimate of eq. (4) [J]: the corrected
        cylinder work, eq. (C2) of models.shaft_correction, or (estimate "flywheel") E itself."""
        if self.correction is None:
            return np.asarray(E_flywheel_J, dtype=float)
        return self.correction.corrected_work(E_flywheel_J)

    def _proposed_step(self, E, est) -> np.ndarray:
        if self.config.law == "orders":
            M_hat = np.asarray(est.torque_orders)
            M = M_hat[harmonic_index(self.config.orders, M_hat.size)]
            if self._targets is not None:
                M = M - self._targets
            return order_step(M, self.config.S_orders, self._g, self.config.mu)
        return update_step(E, self._K)
