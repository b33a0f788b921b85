"""VendorSix: an engine maker's six-cylinder plant as a pythonfmu FMU (tests only).

It looks like another maker's plant, not like ours: inputs ``fuel_index_1..6`` (fuel of
each cylinder as a fraction of its full-load fuel, start 0.5), outputs ``FW_angle_deg``,
``FW_speed_rpm``, ``GEN_angle_deg``, ``GEN_speed_rpm`` (cumulative angles) and
``cyl_work_kJ_1..6`` (true indicated work of each cylinder's last completed cycle [kJ]),
no units declared (pythonfmu writes none). Its physics is the project's (models.plant.Plant
on the W6L32 data at 50 % load, its crankshaft segments stiffer by ``stiffness_factor``)
with the per-cylinder fuel gains of ``vendor_six.json`` (resources/):
fuel_n = gain_n * fuel_index_n * full-load fuel.

Boolean parameter ``zero_until_first_step``: report 0 for every shaft output until the
first doStep, as some makers' plants do (the plant start-up contract, fmus/ports.py).
"""

import json
import math
from pathlib import Path

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

N_CYL = 6
SHAFT = ("FW_angle_deg", "FW_speed_rpm", "GEN_angle_deg", "GEN_speed_rpm")
TO_VENDOR = (180.0 / math.pi, 30.0 / math.pi, 180.0 / math.pi, 30.0 / math.pi)


class VendorSix(Fmi2Slave):
    """A vendor-style six-cylinder plant (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.fuel_index = [0.5] * N_CYL
        self.zero_until_first_step = False
        self._plant = None
        self._stepped = False
        for n in range(N_CYL):
            self.register_variable(
                Real(
                    f"fuel_index_{n + 1}",
                    causality=Fmi2Causality.input,
                    start=0.5,
                    getter=lambda n=n: self.fuel_index[n],
                    setter=lambda v, n=n: self.fuel_index.__setitem__(n, v),
                )
            )
        for i, name in enumerate(SHAFT):
            self.register_variable(
                Real(name, causality=Fmi2Causality.output, getter=lambda i=i: self._shaft(i))
            )
        for n in range(N_CYL):
            self.register_variable(
                Real(
                    f"cyl_work_kJ_{n + 1}",
                    causality=Fmi2Causality.output,
                    getter=lambda n=n: self._work_kJ(n),
                )
            )
        self.register_variable(
            Boolean(
                "zero_until_first_step",
                causality=Fmi2Causality.parameter,
                variability=Fmi2Variability.fixed,
            )
        )

    def enter_initialization_mode(self):
        from models.cylinder import cylinder_tables, injection_for_fuel_s
        from models.engine_data import load_engine
        from models.plant import Plant

        data = json.loads(Path(self.resources, "vendor_six.json").read_text(encoding="utf-8"))
        engine = load_engine(data["engine"])
        if data.get("stiffness_factor", 1.0) != 1.0:
            engine = engine.with_rigid_crankshaft(data["stiffness_factor"])
        self._plant = Plant(engine, data["load"], injector_gain=data["gain"])
        self._u_dead = float(injection_for_fuel_s(0.0, engine))
        self._u_per_index = float(
            injection_for_fuel_s(cylinder_tables(engine, 1.0).fuel_ref_kg, engine) - self._u_dead
        )

    def _shaft(self, i):
        if self._plant is None or (self.zero_until_first_step and not self._stepped):
            return 0.0
        return self._plant.shaft_outputs[i] * TO_VENDOR[i]

    def _work_kJ(self, n):
        return 0.0 if self._plant is None else float(self._plant.indicated_work_J[n]) / 1e3

    def do_step(self, current_time, step_size):
        u_s = [self._u_dead + max(x, 0.0) * self._u_per_index for x in self.fuel_index]
        self._plant.advance(step_size, u_s)
        self._stepped = True
        return True
