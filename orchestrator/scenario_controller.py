"""The [controller] section of a scenario: balancing law, estimate, step length, windows,
cut-off; and the one map of the scenario's law names to the models' (METHOD_LAWS)."""

from __future__ import annotations

from dataclasses import dataclass

from models.balancer import BalancerConfig
from models.shaft_correction import ESTIMATES
from orchestrator.scenario_schema import scenario_key as opt

#: scenario `controller.method` -> models.balancer law (BalancerConfig.law and the balancer
#: FMU's `method`): the one place the user's names are mapped to the models' names
METHOD_LAWS = {"diagonal": "diagonal", "full-A": "full", "frequency": "orders"}
METHODS = tuple(METHOD_LAWS)


@dataclass(frozen=True)
class ControllerSection:
    """Balancing controller: eq. (14) with K = -mu A^-1 (full-A), eq. (17) (diagonal), or
    the frequency-domain law (section 4), acting on the estimate `estimate`
    (models.balancer.BalancerConfig.estimate, the balancer FMU's parameter ``estimate``)."""

    method: str = opt("diagonal", "choice", "balancing law", choices=METHODS)
    estimate: str = opt(
        BalancerConfig.estimate,
        "choice",
        "what the law equalises: corrected = the cylinder work, the crank-to-flywheel "
        "transfer removed with the engine's shaft model (models.shaft_correction); "
        "flywheel = the paper's flywheel estimate of eq. (4) as it is (biased per "
        "cylinder on a flexible crankshaft)",
        choices=ESTIMATES,
    )
    mu: float = opt(
        BalancerConfig.mu,
        "float",
        "step length mu, convergence for 0 < mu < 2 [-]",
        lo=0.0,
        hi=2.0,
        lo_open=True,
        hi_open=True,
    )
    settle_cycles: int = opt(
        BalancerConfig.settle_cycles,
        "int",
        "engine cycles to wait after an update (studies/balancer_defaults.py)",
        lo=0,
        hi=10000,
    )
    average_cycles: int = opt(
        BalancerConfig.average_cycles,
        "int",
        "engine cycles averaged per measurement (studies/balancer_defaults.py)",
        lo=1,
        hi=10000,
    )
    iterations: int = opt(
        BalancerConfig.n_iterations, "int", "balancing iterations (updates of u)", lo=0, hi=100
    )
    cutoff_order: float | None = opt(
        None,
        "float",
        "low-pass cut-off of the torque estimate (stage 2) [order]; default derived from "
        "the engine's cylinder count and first crankshaft mode "
        "(models.engine_settings.default_cutoff_order: 3 on w7l32 and w9l32, 2.5 on w6l32)",
        lo=0.0,
        hi=50.0,
        lo_open=True,
    )
    orders: tuple[float, ...] | None = opt(
        None,
        "floats",
        "torque orders the frequency method drives to zero; default the "
        "lowest (N-1)//2 (as many as the N-1 decoupled injections can zero)",
        lo=0.5,
        hi=50.0,
    )

    def frequency_orders(self, n_cyl: int) -> tuple[float, ...]:
        """The orders of the frequency-domain law for an N-cylinder engine."""
        if self.orders is not None:
            return self.orders
        return tuple(0.5 * k for k in range(1, (n_cyl - 1) // 2 + 1))
