"""Test FMU: y = k * u (direct feedthrough), evaluated in doStep and in initialisation."""

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real


class MtGain(Fmi2Slave):
    """Static gain with an Integer pass-through n_out = n_in."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.k = 1.0
        self.u = 0.0
        self.y = 0.0
        self.n_in = 0
        self.n_out = 0
        self.register_variable(
            Real("k", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable)
        )
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(
            Real("y", causality=Fmi2Causality.output, getter=lambda: self.k * self.u)
        )
        self.register_variable(
            Integer("n_in", causality=Fmi2Causality.input, variability=Fmi2Variability.discrete)
        )
        self.register_variable(
            Integer(
                "n_out",
                causality=Fmi2Causality.output,
                variability=Fmi2Variability.discrete,
                getter=lambda: self.n_in,
            )
        )

    def do_step(self, current_time, step_size):
        return True
