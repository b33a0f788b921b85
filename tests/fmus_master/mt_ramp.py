"""Test FMU: output y = slope * t + offset, evaluated at the end of each step."""

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real


class MtRamp(Fmi2Slave):
    """Ramp source with an Integer step counter."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.slope = 1.0
        self.offset = 0.0
        self.y = 0.0
        self.steps = 0
        self.register_variable(
            Real("slope", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable)
        )
        self.register_variable(
            Real("offset", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable)
        )
        self.register_variable(Real("y", causality=Fmi2Causality.output))
        self.register_variable(
            Integer("steps", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete)
        )

    def enter_initialization_mode(self):
        self.y = self.offset

    def do_step(self, current_time, step_size):
        self.y = self.slope * (current_time + step_size) + self.offset
        self.steps += 1
        return True
