"""Sensor faults (missing ticks, a stuck timer, noise, tooth-spacing errors) are detected
in the measurement window and reported; the balancer holds its injections instead of acting
on bad data and measures again (models.data_quality, models.faults.FaultyEncoder)."""

import functools

import numpy as np
import pytest

from models.balancer import BalancerConfig
from models.closed_loop import default_encoder, default_plant, run_closed_loop
from models.cylinder import cylinder_tables
from models.data_quality import QualityConfig, check_sensor_data, window_problems
from models.engine_data import load_engine
from models.errors import ModelError
from models.estimator import EstimatorConfig, estimate_work
from models.faults import FaultyEncoder, SensorFault
from models.sensors import CHANNELS, Encoder, Events

ENGINE = load_engine("w7l32")
A = ENGINE.injector_rate_kg_s * cylinder_tables(ENGINE, 0.5).work_comb_J_per_kg


@functools.cache
def window(faults=(), **encoder_options):
    """Events of cycles 1 to 9 of a steady run of the default plant (whole cycles)."""
    config = default_encoder(**encoder_options)
    plant = default_plant()
    encoder = Encoder(
        config,
        plant.t,
        plant.flywheel_angle,
        plant.flywheel_speed,
        plant.generator_angle,
        plant.generator_speed,
    )
    encoder = FaultyEncoder(encoder, faults) if faults else encoder
    parts = []
    for _ in range(round(12 * ENGINE.cycle_s / 0.002)):
        plant.advance(0.002, plant.u_nominal_s)
        parts.append(
            encoder.update(
                plant.t,
                plant.flywheel_angle,
                plant.flywheel_speed,
                plant.generator_angle,
                plant.generator_speed,
            )
        )
    ev = Events.concatenate(parts)
    cams = ev.cam_s
    lo, hi = cams[1], cams[10] + 0.25 * (cams[10] - cams[9])
    return Events(
        *(
            np.asarray(getattr(ev, c))[
                (np.asarray(getattr(ev, c)) >= lo) & (np.asarray(getattr(ev, c)) <= hi)
            ]
            for c in CHANNELS
        )
    ), config


def problems(faults=(), **encoder_options):
    ev, config = window(faults, **encoder_options)
    return window_problems(ev, ENGINE, EstimatorConfig(encoder=config), estimate_work)


@pytest.mark.slow
def test_good_data_passes_and_quantisation_noise_is_as_expected():
    ev, config = window()
    report = check_sensor_data(ev, config)
    assert report.problems == () and report.cycles == 9
    assert set(report.ticks_per_cycle) == {2 * config.flywheel_ticks_per_rev}
    assert report.noise_counts == pytest.approx(1 / np.sqrt(3), rel=0.1)  # uniform quantisation
    assert problems() == [] and problems(ideal=True) == []


@pytest.mark.parametrize(
    "faults, options, reason",
    [
        ((SensorFault("missing_ticks", 0.5, every=37),), {}, "missing ticks: "),
        ((SensorFault("stuck_timer", 1.0, 1.05),), {}, "stuck timer: "),
        ((SensorFault("noise", 0.0, amount=5e-6),), {}, "noise: "),
        ((), {"jitter_s": 5e-6}, "noise: "),
        (
            (),
            {"flywheel_mark_error_rad": np.random.default_rng(1).normal(0, 2e-4, 40).tolist()},
            "tooth spacing: ",
        ),
    ],
)
@pytest.mark.slow
def test_each_sensor_fault_is_detected_and_named(faults, options, reason):
    if "flywheel_mark_error_rad" in options:
        options = {"flywheel_mark_error_rad": np.array(options["flywheel_mark_error_rad"])}
        found = window_problems(*_uncached(options))
    else:
        found = problems(faults, **options)
    assert found and found[0].startswith(reason)


def _uncached(options):
    ev, config = window.__wrapped__((), **options)
    return ev, ENGINE, EstimatorConfig(encoder=config), estimate_work


def test_bad_sensor_fault_parameters_are_refused_naming_the_field():
    with pytest.raises(ModelError, match="^kind: "):
        SensorFault("gremlins")
    with pytest.raises(ModelError, match="^end_s: "):
        SensorFault("noise", 2.0, 1.0, amount=1e-6)
    with pytest.raises(ModelError, match="^amount: "):
        SensorFault("noise")
    with pytest.raises(ModelError, match="^max_noise_counts: "):
        QualityConfig(max_noise_counts=0.0)


@pytest.mark.parametrize(
    "fault, reason",
    [
        (SensorFault("missing_ticks", 1.5, 2.5, every=50), "missing ticks"),
        (SensorFault("stuck_timer", 2.0, 2.02), "stuck timer"),
        (SensorFault("noise", 1.5, 2.5, amount=8e-6), "noise"),
    ],
)
@pytest.mark.slow
def test_balancer_holds_injections_during_a_sensor_fault_then_balances(fault, reason):
    plant = default_plant()
    cfg = BalancerConfig(
        law="diagonal",
        mu=0.8,
        a_J_per_s=A,
        n_iterations=2,
        settle_cycles=5,
        average_cycles=20,
        u_min_s=ENGINE.u_min_s,
        u_max_s=ENGINE.u_max_s,
    )
    r = run_closed_loop(
        plant,
        default_encoder(),
        cfg,
        reference=False,
        quality=QualityConfig(),
        sensor_faults=(fault,),
    )
    assert len(r.discarded) == 1
    k, start, end, text = r.discarded[0]
    assert k == 0 and start < fault.end_s and end > fault.start_s and text.startswith(reason)
    np.testing.assert_array_equal(r.u_s[0], plant.u_nominal_s)  # nothing acted on bad data
    assert r.window_s[0][0] > fault.end_s  # E(0) measured afterwards
    assert 1 - r.std_J[-1] / r.std_J[0] > 0.6  # two iterations


def test_faulty_encoder_is_an_event_encoder_without_the_fault_free_fast_path():
    from models.stepping import EventEncoder

    plant = default_plant()
    inner = Encoder(default_encoder(), plant.t, *plant.shaft_outputs)
    enc = FaultyEncoder(inner, [SensorFault("missing_ticks", every=2)])
    assert isinstance(inner, EventEncoder) and isinstance(enc, EventEncoder)
    assert enc.config is inner.config
    assert not hasattr(enc, "update_times")  # it would bypass the faults
