"""Test FMU: x(t + h) = x(t) + h * u (explicit Euler), start value x0."""

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class MtIntegrator(Fmi2Slave):
    """Integrator; do_step returns False (fmi2Discard) once t + h > fail_after [s]."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x0 = 0.0
        self.fail_after = 1e300
        self.u = 0.0
        self.x = 0.0
        self.register_variable(
            Real("x0", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed)
        )
        self.register_variable(
            Real("fail_after", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed)
        )
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("x", causality=Fmi2Causality.output))

    def enter_initialization_mode(self):
        self.x = self.x0

    def do_step(self, current_time, step_size):
        if current_time + step_size > self.fail_after:
            return False
        self.x += step_size * self.u
        return True
