"""Test FMU: an engine maker's plant as issue 14 met one. It reports zero shaft angles and
speeds until its first step, then a shaft turning at 750 rpm with a half-order ripple
(tests.fmu_helpers.shaft_trajectory at the end of each step). No shaft_time output; the
inputs u[1..7] are taken and ignored."""

import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Real

SHAFT = ("flywheel_angle", "flywheel_speed", "generator_angle", "generator_speed")


def shaft(t, w=78.54, ripple=0.002):
    """tests.fmu_helpers.shaft_trajectory in plain floats [rad, rad/s]."""
    a = 0.5 * w
    return (
        w * t + ripple * math.sin(a * t),
        w + ripple * a * math.cos(a * t),
        w * t - 0.01 + 0.5 * ripple * math.sin(a * t - 0.3),
        w + 0.5 * ripple * a * math.cos(a * t - 0.3),
    )


class LtLateShaft(Fmi2Slave):
    """Zero outputs until the first doStep, then the shaft at the step's end."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.out = [0.0] * 4
        self.u = [0.0] * 7
        for i in range(7):
            self.register_variable(
                Real(
                    f"u[{i + 1}]",
                    causality=Fmi2Causality.input,
                    start=0.0,
                    getter=lambda i=i: self.u[i],
                    setter=lambda v, i=i: self.u.__setitem__(i, v),
                )
            )
        for k, name in enumerate(SHAFT):
            self.register_variable(
                Real(name, causality=Fmi2Causality.output, getter=lambda k=k: self.out[k])
            )

    def do_step(self, current_time, step_size):
        self.out = list(shaft(current_time + step_size))
        return True
