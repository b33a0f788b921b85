"""FMU adapter of the engine-generator set (models.plant.Plant): injections in, shaft motion out.

Inputs ``u[1..N]``: injection duration per cylinder [s], held over the step.
Outputs: ``flywheel_angle`` [rad], ``flywheel_speed`` [rad/s], ``generator_angle`` [rad],
``generator_speed`` [rad/s] (the ports an engine maker's plant offers), ``shaft_time`` [s]
(the time those four belong to: the start time plus the plant's own time), and for analysis
``E_true[1..N]`` (true indicated work of each cylinder's latest completed cycle [J]) and
``mean_power`` [W]. ``u_nominal[1..N]`` (calculated parameter) is the injection that gives
``load`` with ideal injectors.

Parameters: ``engine`` (shipped name or TOML path, same cylinder count as the ports),
``load`` (fraction of rated power), and the injector errors ``injector_gain[1..N]`` and
``injector_offset[1..N]`` [kg]; the fault schedule of models.faults (`FaultyPlant`): an
injector fault on ``fault_cylinder`` (0: none) delivering ``fault_factor`` times its fuel
from ``fault_start`` [s] (0: fuel cut), drifting by ``fault_drift`` [1/s] until
``fault_end`` [s] (0: never), and a load step: every cylinder's fuel changes by
``load_step`` (fraction, 0: none) from ``load_step_time`` [s].

doStep(t, h) is ``Plant.advance(h, u)`` with the inputs set before it; the outputs are
then the plant's state at t + h, and ``shaft_time`` says so, so that the encoders know
the time of their samples in every master (docs/architecture.md). Before the first step
the outputs are the initial state at the start time. Outputs do not depend directly on u.
"""

import numpy as np

from fmus.adapter import Adapter, with_parameter_names
from fmus.ports import ANGLE_SPEED_PORTS, SHAFT_TIME_PORT, indexed, model_time
from models.errors import ModelError
from models.faults import FaultyPlant, InjectorFault, LoadStep
from models.plant import Plant


class PowerBalancePlant(Adapter):
    description = (
        "Medium-speed diesel generating set: cylinders, lumped-mass crankshaft eq. (1), "
        "flexible coupling and generator on the grid (powerbalance models.plant)"
    )

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        cfg = self.build_config
        self.n_cyl = int(cfg.get("n_cyl", 7))
        n = self.n_cyl
        p = self.port
        p(
            "engine",
            "String",
            "parameter",
            start=cfg["engine"],
            description="engine data: shipped name or TOML path (same cylinder count as the ports)",
        )
        p(
            "load",
            "Real",
            "parameter",
            start=float(cfg.get("load", 0.5)),
            description="load as a fraction of rated power",
        )
        self._vr_gain = self.ports(
            indexed("injector_gain", n),
            "Real",
            "parameter",
            start=1.0,
            description="injector gain error (delivered / nominal fuel)",
        )
        self._vr_offset = self.ports(
            indexed("injector_offset", n),
            "Real",
            "parameter",
            start=0.0,
            unit="kg",
            description="injector fuel offset per injection",
        )
        p(
            "fault_cylinder",
            "Integer",
            "parameter",
            start=0,
            description="cylinder 1..N with an injector fault (0: none)",
        )
        p(
            "fault_factor",
            "Real",
            "parameter",
            start=1.0,
            description="fuel the faulty injector delivers from fault_start, x nominal (0: fuel cut)",
        )
        p(
            "fault_drift",
            "Real",
            "parameter",
            start=0.0,
            description="drift of fault_factor after fault_start [1/s]",
        )
        p(
            "fault_start",
            "Real",
            "parameter",
            start=0.0,
            unit="s",
            description="injector fault from",
        )
        p(
            "fault_end",
            "Real",
            "parameter",
            start=0.0,
            unit="s",
            description="the drift stops at this time (0: never)",
        )
        p(
            "load_step_time",
            "Real",
            "parameter",
            start=0.0,
            unit="s",
            description="time of the load step",
        )
        p(
            "load_step",
            "Real",
            "parameter",
            start=0.0,
            description="fuel change of every cylinder at load_step_time (fraction, 0: no step)",
        )
        u0 = cfg.get("u_nominal_s", [0.0] * n)
        self._vr_u = np.array(
            [
                p(name, "Real", "input", start=float(u), unit="s", description="injection duration")
                for name, u in zip(indexed("u", n), u0)
            ]
        )
        self._vr_unom = self.ports(
            indexed("u_nominal", n),
            "Real",
            "calculatedParameter",
            unit="s",
            description="injection duration giving `load` with ideal injectors",
        )
        self._vr_shaft = np.array(
            [
                p(name, "Real", "output", unit=unit, description=desc)
                for name, unit, desc in (*ANGLE_SPEED_PORTS, SHAFT_TIME_PORT)
            ]
        )
        self._vr_E = self.ports(
            indexed("E_true", n),
            "Real",
            "output",
            variability="discrete",
            unit="J",
            description="true indicated work of the latest completed cycle",
        )
        self._vr_P = p("mean_power", "Real", "output", unit="W", description="mean engine power")
        self.finish_ports()
        # the per-step copies in and out as slices (basic indexing, no index arrays)
        self._sl_u, self._sl_shaft, self._sl_E = (
            self.span(self._vr_u),
            self.span(self._vr_shaft),
            self.span(self._vr_E),
        )
        self.plant = None

    def _build(self):
        engine = self.engine_parameter(self.n_cyl)
        self.core = Plant(
            engine,
            self.value("load"),
            injector_gain=self.values(self._vr_gain),
            injector_offset_kg=self.values(self._vr_offset),
        )
        faults = self._faults()
        self.plant = FaultyPlant(self.core, faults) if faults else self.core
        self._start_s = self._t  # setupExperiment's start time: the plant's own t is 0 there
        self._reals[self._vr_unom] = self.core.u_nominal_s
        self._work = None  # the plant's indicated_work_J in the E_true ports
        self._publish()

    def _faults(self) -> tuple:
        """The models.faults schedule the fault parameters describe."""
        v = self.value
        faults = []
        if v("fault_cylinder") != 0:
            faults.append(
                with_parameter_names(
                    InjectorFault,
                    _INJECTOR_FAULT,
                    v("fault_cylinder"),
                    v("fault_start"),
                    v("fault_factor"),
                    v("fault_drift"),
                    model_time(v("fault_end")),
                )
            )
            if v("fault_cylinder") > self.n_cyl:
                raise ModelError(
                    f"fault_cylinder: must be 0 (none) or a cylinder 1..{self.n_cyl}, "
                    f"got {v('fault_cylinder')}"
                )
        if v("load_step") != 0.0:
            faults.append(
                with_parameter_names(LoadStep, _LOAD_STEP, v("load_step_time"), v("load_step"))
            )
        return tuple(faults)

    def _step(self, t, h):
        self.plant.advance(h, self._reals[self._sl_u])  # a view: the plant keeps no reference to it
        self._publish()

    def _publish(self):
        pl, r = self.plant, self._reals
        r[self._sl_shaft] = (*pl.shaft_outputs, self._start_s + pl.t)
        work = (
            pl.indicated_work_J
        )  # replaced, never changed in place, when a cycle's work is reported
        if work is not self._work:
            r[self._sl_E] = self._work = work
        r[self._vr_P] = pl.mean_power_W

    # Plant.get_state/set_state are bit-exact (tests/test_plant.py); FaultyPlant keeps no
    # state of its own but the last applied injections, an output.
    def _save_model(self):
        return self.core.get_state()

    def _restore_model(self, state):
        self.core.set_state(state)
        self._work = None


#: models.faults field -> plant FMU parameter
_INJECTOR_FAULT = {
    "cylinder": "fault_cylinder",
    "start_s": "fault_start",
    "factor": "fault_factor",
    "drift_per_s": "fault_drift",
    "end_s": "fault_end",
}
_LOAD_STEP = {"start_s": "load_step_time", "fraction": "load_step"}
