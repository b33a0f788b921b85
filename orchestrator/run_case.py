"""Scenario -> model objects (engine, injectors, sensors, balancer configuration): the
same case for every master."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from models.balancer import BalancerConfig
from models.cylinder import cylinder_tables
from models.engine_data import EngineData, load_engine
from models.engine_settings import estimator_for_engine
from models.plant import nominal_injection_and_gain
from models.sensitivity import Sensitivity, model_sensitivity
from models.sensors import EncoderConfig
from orchestrator.scenario_sections import METHOD_LAWS, Scenario


@dataclass(frozen=True)
class Case:
    """A scenario turned into model objects: the same for every master.

    engine_file : the engine TOML the FMUs bundle (a variant if the scenario changes it).
    u0_s : initial injections: u_nominal at the scenario's load, ideal injectors [s].
    a_J_per_s : diagonal sensitivity dE_n/du_n for eq. (17) [J/s].
    sensitivity : models.sensitivity.Sensitivity from the model (full-A, frequency) or None.
    orders : the torque orders the frequency-domain law drives to zero.
    vendor : orchestrator.vendor_plant.VendorPlant of a vendor plant, else None; then u0_s,
        a_J_per_s and the limits are in the SI unit of its command (vendor.command_unit).
    measured : orchestrator.plant_sensitivity.PlantSensitivity the balancer uses (a vendor
        plant's), or None: for a vendor plant the case is then only good for measuring it.
    """

    scenario: Scenario
    engine: EngineData
    engine_file: Path
    gains: np.ndarray
    offsets_kg: np.ndarray
    encoder: EncoderConfig
    balancer: BalancerConfig
    u0_s: np.ndarray
    a_J_per_s: float
    sensitivity: Sensitivity | None
    orders: tuple[float, ...]
    vendor: object = None
    measured: object = None


def build_case(scenario: Scenario, work_dir: Path, measured=None) -> Case:
    """Engine, injectors, sensors and balancer configuration of `scenario`; for a vendor
    plant the balancer's start command and range are the plant's and its sensitivity is
    `measured` (orchestrator.plant_sensitivity; a placeholder a = 1 if None)."""

    engine_file = scenario.engine.engine_file(work_dir)
    engine = load_engine(engine_file)
    n = engine.n_cyl
    c = scenario.controller
    encoder = scenario.sensors.encoder_config()
    cutoff = {} if c.cutoff_order is None else {"cutoff_order": c.cutoff_order}
    estimator = estimator_for_engine(engine, encoder, **cutoff)  # derived cut-off if unset
    vendor, sens, orders, extra = None, None, (), {}
    if scenario.plant_fmu.path is not None:
        from orchestrator.engine_variant import write_engine_variant
        from orchestrator.vendor_plant import vendor_plant

        vendor = vendor_plant(scenario.plant_fmu, engine, (engine.u_min_s, engine.u_max_s))
        engine_file = write_engine_variant(engine_file, None, 1.0, work_dir, vendor.u_range)
        engine = load_engine(engine_file)
        u0, a = vendor.u0, 1.0 if measured is None else measured.a_J_per_unit
        if measured is not None and c.method != "diagonal":
            sens = _as_sensitivity(measured)
    else:
        # Plant.u_nominal_s and eq. (17)'s a = k W_comb (as fmus.build's start values)
        u0, a = nominal_injection_and_gain(engine, cylinder_tables(engine, scenario.engine.load))
        if c.method != "diagonal":
            sens = model_sensitivity(engine, scenario.engine.load, estimator)
    if sens is not None:
        extra["A"] = sens.A_J_per_s
        if c.method == "frequency":
            orders = c.frequency_orders(n)
            extra["orders"] = orders
            extra["S_orders"] = sens.S_orders[[round(2 * o) for o in orders]]
    law = METHOD_LAWS[c.method] if vendor is None or measured is not None else "diagonal"
    config = BalancerConfig(
        law=law,
        estimate=c.estimate,
        load=scenario.engine.load,  # the correction's operating point: known, not inferred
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
        vendor,
        measured,
    )


def _as_sensitivity(measured):
    """A measured PlantSensitivity as models.sensitivity.Sensitivity (A, S_orders)."""
    from models.sensitivity import Sensitivity

    return Sensitivity(
        measured.A, measured.S_orders, None, np.asarray(measured.u0), np.asarray(measured.du)
    )
