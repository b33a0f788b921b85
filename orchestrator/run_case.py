"""Scenario -> model objects (engine, injectors, sensors, balancer configuration): the
same case for every master."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from models.balancer import BalancerConfig
from models.cylinder import cylinder_tables
from models.engine_data import load_engine
from models.engine_settings import estimator_for_engine
from models.plant import nominal_injection_and_gain
from models.sensitivity import model_sensitivity
from orchestrator.scenario_sections import Scenario

LAWS = {"diagonal": "diagonal", "full-A": "full", "frequency": "orders"}


@dataclass(frozen=True)
class Case:
    """A scenario turned into model objects: the same for every master.

    engine_file : the engine TOML the FMUs bundle (a variant if the scenario changes it).
    u0_s : initial injections: u_nominal at the scenario's load, ideal injectors [s].
    a_J_per_s : diagonal sensitivity dE_n/du_n for eq. (17) [J/s].
    sensitivity : models.sensitivity.Sensitivity from the model (full-A, frequency) or None.
    orders : the torque orders the frequency-domain law drives to zero.
    """

    scenario: Scenario
    engine: object
    engine_file: Path
    gains: np.ndarray
    offsets_kg: np.ndarray
    encoder: object
    balancer: object
    u0_s: np.ndarray
    a_J_per_s: float
    sensitivity: object
    orders: tuple[float, ...]


def build_case(scenario: Scenario, work_dir: Path) -> Case:
    """Engine, injectors, sensors and balancer configuration of `scenario`."""

    engine_file = scenario.engine.engine_file(work_dir)
    engine = load_engine(engine_file)
    n = engine.n_cyl
    c = scenario.controller
    encoder = scenario.sensors.encoder_config()
    cutoff = {} if c.cutoff_order is None else {"cutoff_order": c.cutoff_order}
    estimator = estimator_for_engine(engine, encoder, **cutoff)  # derived cut-off if unset
    # Plant.u_nominal_s and eq. (17)'s a = k W_comb (as fmus.build's start values)
    u0, a = nominal_injection_and_gain(engine, cylinder_tables(engine, scenario.engine.load))
    sens, orders, extra = None, (), {}
    if c.method != "diagonal":
        sens = model_sensitivity(engine, scenario.engine.load, estimator)
        extra["A"] = sens.A_J_per_s
    if c.method == "frequency":
        orders = c.frequency_orders(n)
        extra["orders"] = orders
        extra["S_orders"] = sens.S_orders[[round(2 * o) for o in orders]]
    config = BalancerConfig(
        law=LAWS[c.method],
        estimate=c.estimate,
        mu=c.mu,
        a_J_per_s=a,
        n_iterations=c.iterations,
        settle_cycles=c.settle_cycles,
        average_cycles=c.average_cycles,
        u_min_s=engine.u_min_s,
        u_max_s=engine.u_max_s,
        estimator=estimator,
        **extra,
    )
    return Case(
        scenario,
        engine,
        engine_file,
        scenario.injectors.gains(n),
        scenario.injectors.offsets_kg(n),
        encoder,
        config,
        u0,
        a,
        sens,
        orders,
    )
