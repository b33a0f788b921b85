"""FMU adapter of the power balancer (models.balancer.Balancer with models.estimator).

Inputs: the encoder event slots (``fw_n``, ``fw_t[1..S]``, the same for ``gen``, ``cam``,
``idx``). Outputs: the injections ``u[1..N]`` [s], the latest work estimates ``E[1..N]``
[J] (0 until the first measurement is complete), ``iteration`` (updates applied so far)
and ``state`` (0 settling, 1 measuring, 2 updating, 3 done; fmus.ports.BALANCER_STATE_CODES).

Per step doStep(t, h) the events set as inputs (FMI 2.0: the values at t, so the events
known by t) are handed to ``Balancer.update(t, events)`` (the events carry their own
times; t only closes a measurement window) and the returned injections become the
outputs, in every master alike.

Parameters: ``method`` ("diagonal" eq. (17), "full" eq. (14) with A, "orders" the
frequency-domain law), ``estimate`` ("corrected", the default: the laws act on the cylinder
work corrected for the crank-to-flywheel transfer, computed from the engine data at
initialisation, models.shaft_correction; "flywheel": the paper's estimate of eq. (4) as it
is), ``mu``, ``n_iterations``, ``settle_cycles``, ``average_cycles``,
``close_margin``, ``cutoff_order`` (stage-2 low-pass), the sensitivity: ``a`` [J/s] for
"diagonal" or a ``sensitivity_file`` (.npz with ``A_J_per_s`` (N, N) and, for "orders",
``S_orders`` and ``orders``), the initial injections ``u0[1..N]`` [s], the engine and the
tick geometry of the sensors (``holes``, ``every``, ``generator_pulses``, ``downsample``),
which must match the encoder's.

With ``quality`` each measurement window is checked (models.data_quality, default limits):
a window of bad sensor data or non-steady operation is discarded, the injections held and
the measurement repeated; cylinders that do not respond to their injection are held as
saturated. Outputs: ``discarded`` (windows discarded so far), ``saturated[1..N]`` (1: held
as saturated) and ``discarded_windows`` (String: JSON list of [k, start [s], end [s],
reason] per discarded window).
"""

import json

import numpy as np

from fmus.adapter import Adapter
from fmus.ports import BALANCER_STATE_CODES, CHANNELS, DEFAULT_SLOTS, event_ports, indexed
from models.balancer import LAWS, Balancer, BalancerConfig
from models.data_quality import QualityConfig
from models.errors import ModelError
from models.estimator import EstimatorConfig
from models.sensors import EncoderConfig
from models.shaft_correction import ESTIMATES

_STATE_CODE = {name: code for code, name in BALANCER_STATE_CODES.items()}


class PowerBalanceBalancer(Adapter):
    description = (
        "Cylinder power balancing (Saxen et al.): torque eq. (2) from encoder events, "
        "work integrals eq. (4), injection updates eq. (14)/(17) (powerbalance models)"
    )

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        cfg = self.build_config
        self.n_cyl = int(cfg.get("n_cyl", 7))
        d, de = BalancerConfig(a_J_per_s=1.0), EncoderConfig()
        p = self.port
        p(
            "engine",
            "String",
            "parameter",
            start=cfg["engine"],
            description="engine data: shipped name or TOML path (same cylinder count as the ports)",
        )
        p(
            "method",
            "String",
            "parameter",
            start=d.law,
            description="update law: diagonal (eq. 17), full (eq. 14, needs A), orders (frequency domain)",
        )
        p(
            "estimate",
            "String",
            "parameter",
            start=d.estimate,
            description="what is balanced: corrected (cylinder work, shaft transfer removed) "
            "or flywheel (eq. 4 as is, the paper)",
        )
        p("mu", "Real", "parameter", start=d.mu, description="step length mu in (0, 2)")
        p(
            "n_iterations",
            "Integer",
            "parameter",
            start=d.n_iterations,
            description="number of updates",
        )
        p(
            "settle_cycles",
            "Integer",
            "parameter",
            start=d.settle_cycles,
            description="whole cycles to wait after each change of u",
        )
        p(
            "average_cycles",
            "Integer",
            "parameter",
            start=d.average_cycles,
            description="whole cycles averaged per measurement",
        )
        p(
            "close_margin",
            "Real",
            "parameter",
            start=d.close_margin,
            description="fraction of a cycle collected after the closing cam event",
        )
        p(
            "cutoff_order",
            "Real",
            "parameter",
            start=EstimatorConfig().cutoff_order,
            description="highest engine order kept by the stage-2 low-pass",
        )
        p(
            "a",
            "Real",
            "parameter",
            start=float(cfg.get("a_J_per_s", 0.0)),
            unit="J/s",
            description="diagonal sensitivity dE_n/du_n for method diagonal without a sensitivity file",
        )
        p(
            "load",
            "Real",
            "parameter",
            start=0.0,
            description="operating point of the shaft correction [fraction of rated power]; "
            "0: the load at which ideal injectors need the mean of u0",
        )
        p(
            "sensitivity_file",
            "String",
            "parameter",
            start="",
            description=".npz with A_J_per_s (N, N) [J/s] and, for method orders, S_orders and orders",
        )
        for name in ("holes", "every", "generator_pulses", "downsample"):
            p(
                name,
                "Integer",
                "parameter",
                start=getattr(de, name),
                description=f"sensor tick geometry: {name} (as in the encoder)",
            )
        p(
            "quality",
            "Boolean",
            "parameter",
            start=False,
            description="check each window: discard bad data or non-steady operation, hold saturated cylinders",
        )
        u0 = cfg.get("u_nominal_s", [0.0] * self.n_cyl)
        self._vr_u0 = np.array(
            [
                p(
                    name,
                    "Real",
                    "parameter",
                    start=float(u),
                    unit="s",
                    description="initial injection duration",
                )
                for name, u in zip(indexed("u0", self.n_cyl), u0)
            ]
        )
        self._vr_n, self._vr_t = {}, {}
        slots = int(cfg.get("slots", DEFAULT_SLOTS))
        for port in event_ports(slots, "input"):
            ch = port.name.split("_")[0]
            vr = p(
                port.name,
                port.type,
                "input",
                variability="discrete",
                unit=port.unit,
                description=f"{CHANNELS[ch][1]} of the last step",
            )
            if port.type == "Integer":
                self._vr_n[ch] = vr
                self._vr_t[ch] = []
            else:
                self._vr_t[ch].append(vr)
        self._vr_t = {ch: np.array(v) for ch, v in self._vr_t.items()}
        self._vr_u = self.ports(
            indexed("u", self.n_cyl),
            "Real",
            "output",
            variability="discrete",
            unit="s",
            description="injection duration",
        )
        self._vr_E = self.ports(
            indexed("E", self.n_cyl),
            "Real",
            "output",
            variability="discrete",
            unit="J",
            description="latest work estimate, eq. (4)",
        )
        self._vr_discarded = p(
            "discarded",
            "Integer",
            "output",
            description="measurement windows discarded so far (quality)",
        )
        self._vr_saturated = self.ports(
            indexed("saturated", self.n_cyl),
            "Integer",
            "output",
            description="1: cylinder held as saturated (quality)",
        )
        self._vr_windows = p(
            "discarded_windows",
            "String",
            "output",
            start="[]",
            description="JSON list of [k, start [s], end [s], reason] per discarded window",
        )
        self._vr_iter = p("iteration", "Integer", "output", description="updates applied so far")
        self._vr_state = p(
            "state", "Integer", "output", description="0 settling, 1 measuring, 2 updating, 3 done"
        )
        self.finish_ports()
        # <ch>_n, <ch>_t[1..S] channel after channel: one block of value references
        self._block = self.span([vr for ch in CHANNELS for vr in (self._vr_n[ch], *self._vr_t[ch])])
        self._slots = slots
        self._counts = slice(self._block.start, self._block.stop, slots + 1)
        self._starts = [
            1 + k * (slots + 1) for k in range(len(CHANNELS))
        ]  # first time in the block
        self.balancer = self._published = None

    def _build(self):
        v = self.value
        engine = self.engine_parameter(self.n_cyl)
        if v("method") not in LAWS:
            raise ModelError(
                f"method: must be one of {LAWS} (diagonal: eq. (17); full: eq. (14) with "
                f"the full A; orders: frequency domain), got {v('method')!r}"
            )
        if v("estimate") not in ESTIMATES:
            raise ModelError(
                f"estimate: must be one of {ESTIMATES} (corrected: the cylinder work with the "
                f"shaft transfer removed; flywheel: eq. (4) as is), got {v('estimate')!r}"
            )
        sens = {}
        if v("sensitivity_file"):
            sens = _read_sensitivity(v("sensitivity_file"), self.n_cyl)
        elif v("estimate") == "flywheel" and v("method") == "diagonal" and not v("a") > 0:
            raise ModelError(
                f"a: the diagonal sensitivity must be > 0 [J/s] for method 'diagonal' "
                f"without a sensitivity_file, got {v('a')!r}"
            )
        encoder = EncoderConfig(
            holes=v("holes"),
            every=v("every"),
            generator_pulses=v("generator_pulses"),
            downsample=v("downsample"),
        )
        config = BalancerConfig(
            law=v("method"),
            estimate=v("estimate"),
            mu=v("mu"),
            n_iterations=v("n_iterations"),
            settle_cycles=v("settle_cycles"),
            average_cycles=v("average_cycles"),
            close_margin=v("close_margin"),
            a_J_per_s=v("a") if v("a") > 0 else None,
            load=v("load") if v("load") > 0 else None,
            u_min_s=engine.u_min_s,
            u_max_s=engine.u_max_s,
            estimator=EstimatorConfig(cutoff_order=v("cutoff_order"), encoder=encoder),
            **sens,
        )
        self.balancer = Balancer(
            engine,
            config,
            self.values(self._vr_u0),
            quality=QualityConfig() if v("quality") else None,
        )
        self._published = None
        self._publish()

    def _step(self, t, h):
        self.balancer.update_times(t, self._slot_times())
        self._publish()

    def _slot_times(self) -> list:
        """Per channel the first ``<ch>_n`` slot times (lists, CHANNELS order), read from
        the block of event ports at once."""
        block = self._reals[self._block].tolist()
        counts = self._ints[self._counts].tolist()
        size = self._slots
        times = []
        for start, n in zip(self._starts, counts):
            if not 0 <= n <= size:
                ch = list(CHANNELS)[len(times)]
                raise ModelError(
                    f"{ch}_n: {n} events but {size} slots {ch}_t[1..{size}]; "
                    "expected 0 <= count <= slots"
                )
            times.append(block[start : start + n])
        return times

    def _publish(self):
        """Outputs from the balancer, rewritten only when they may have changed: u and E_J
        are replaced (never changed in place) when a window closes, which also changes the
        state, iteration or discard count; saturated is compared by value."""
        b = self.balancer
        key = (b.u, b.E_J, b.saturated.tobytes(), b.iteration, b.state, len(b.discarded))
        last = self._published
        if last is not None and b.u is last[0] and b.E_J is last[1] and key[2:] == last[2:]:
            return
        self._published = key
        self._reals[self._vr_u] = b.u
        self._reals[self._vr_E] = np.where(np.isfinite(b.E_J), b.E_J, 0.0)
        self._ints[self._vr_iter] = b.iteration
        self._ints[self._vr_state] = _STATE_CODE[b.state]
        self._ints[self._vr_saturated] = b.saturated
        if self._ints[self._vr_discarded] != len(b.discarded):
            self._ints[self._vr_discarded] = len(b.discarded)
            self._other[self._vr_windows] = json.dumps([list(d) for d in b.discarded])

    def _save_model(self):
        return self.balancer.get_state()

    def _restore_model(self, state):
        self.balancer.set_state(state)
        self._published = None


def _read_sensitivity(path, n):
    """A (and for the orders law S_orders, orders) from an .npz file written by numpy."""
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except (OSError, ValueError) as exc:
        raise ModelError(f"sensitivity_file: cannot read {path!r} as .npz: {exc}") from None
    if "A_J_per_s" not in data or data["A_J_per_s"].shape != (n, n):
        shape = data["A_J_per_s"].shape if "A_J_per_s" in data else "missing"
        raise ModelError(
            f"sensitivity_file: {path!r} needs A_J_per_s of shape ({n}, {n}), got {shape}"
        )
    out = {"A": data["A_J_per_s"].astype(float)}
    if "S_orders" in data:
        out["S_orders"] = data["S_orders"]
        out["orders"] = tuple(float(o) for o in data.get("orders", ()))
    return out
