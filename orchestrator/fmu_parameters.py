"""Scenario -> parameters of the three FMUs (plant, encoders, balancer) and the balancer's
sensitivity file.

The sensor and balancer parameters are read from the case's model objects
(`models.sensors.EncoderConfig`, `models.balancer.BalancerConfig`), not from the scenario:
the scenario's names are mapped to the models' once (`orchestrator.scenario_sections`,
`orchestrator.run_case`), and the models' to the FMUs' parameter names here, the inverse of
what the adapters in `fmus/` do."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fmus.ports import fmi_time
from orchestrator.errors import InputError
from orchestrator.run_case import Case
from orchestrator.scenario_sections import FMI_INTEGER_MAX

ROLE_FMUS = {
    "plant": "PowerBalancePlant",
    "encoders": "PowerBalanceEncoders",
    "balancer": "PowerBalanceBalancer",
}


def fmu_parameters(case: Case, sensitivity_file: Path | None) -> dict:
    """Parameters of the three FMUs (role -> {variable: value}) for `case`."""
    sc = case.scenario
    sen, enc, bal = sc.sensors, case.encoder, case.balancer
    geometry = dict(
        holes=enc.holes,
        every=enc.every,
        generator_pulses=enc.generator_pulses,
        downsample=enc.downsample,
    )
    plant = {"load": sc.engine.load}
    plant.update({f"injector_gain[{i + 1}]": float(g) for i, g in enumerate(case.gains)})
    plant.update({f"injector_offset[{i + 1}]": float(o) for i, o in enumerate(case.offsets_kg)})
    encoders = dict(
        geometry,
        timer_hz=enc.timer_hz,
        timer_error_ppm=enc.timer_error_ppm,
        jitter=enc.jitter_s,
        ideal=enc.ideal,
        seed=enc.seed,
        flywheel_mark_error_rms=sen.mark_error_rms_rad,
        generator_mark_error_rms=sen.mark_error_rms_rad,
        mark_seed=sen.seed,
    )
    balancer = dict(
        geometry,
        method=bal.law,
        mu=bal.mu,
        n_iterations=bal.n_iterations,
        settle_cycles=bal.settle_cycles,
        average_cycles=bal.average_cycles,
        cutoff_order=bal.estimator.cutoff_order,
        estimate=bal.estimate,
        load=bal.load or 0.0,
        a=case.a_J_per_s,
        sensitivity_file=str(sensitivity_file) if sensitivity_file else "",
    )
    balancer.update({f"u0[{i + 1}]": float(u) for i, u in enumerate(case.u0_s)})
    f = sc.faults
    if f.active:  # models.faults / models.data_quality in the FMUs
        plant.update(
            fault_cylinder=f.cylinder,
            fault_factor=f.factor,
            fault_drift=f.drift_per_s,
            fault_start=f.start_s,
            fault_end=fmi_time(f.end_s),
            load_step_time=f.load_step_s or 0.0,
            load_step=f.load_step if f.load_step_s is not None else 0.0,
        )
        encoders.update(
            sensor_fault=f.sensor,
            sensor_fault_start=f.sensor_start_s,
            sensor_fault_end=fmi_time(f.sensor_end_s),
            sensor_fault_every=f.sensor_every,
            sensor_fault_noise=f.sensor_noise_s if f.sensor == "noise" else 0.0,
        )
        balancer["quality"] = True
    if sc.plant_fmu.path is not None:
        plant = {}  # a vendor plant keeps its own parameters
    params = {"plant": plant, "encoders": encoders, "balancer": balancer}
    _check_integers(params)
    return params


def _check_integers(params: dict) -> None:
    """InputError if an Integer parameter does not fit fmi2Integer (32 bits): the FMU would
    cut it silently or fail at initialisation."""
    lo, hi = -FMI_INTEGER_MAX - 1, FMI_INTEGER_MAX
    bad = [
        f"{role}.{name}: {value} is outside the FMI Integer range [{lo}, {hi}]"
        for role, values in params.items()
        for name, value in values.items()
        if isinstance(value, int) and not isinstance(value, bool) and not lo <= value <= hi
    ]
    if bad:
        raise InputError("FMU parameters: " + "; ".join(bad))


def write_sensitivity_file(case: Case, folder: Path) -> Path | None:
    """The .npz the balancer FMU reads for full-A and frequency (None for diagonal)."""
    if case.sensitivity is None:
        return None
    path = (folder / "sensitivity.npz").resolve()
    extra = {}
    if case.orders:
        extra = dict(S_orders=case.balancer.S_orders, orders=np.asarray(case.orders))
    np.savez(path, A_J_per_s=case.sensitivity.A_J_per_s, **extra)
    return path
