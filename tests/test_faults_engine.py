"""Engine faults in the monolithic closed loop (models.faults, models.data_quality):
a misfiring or weak cylinder is reported as saturated and the others are balanced with the
total work kept; a load step or injector drift makes a window non-steady: it is discarded,
the injections held, and the measurement repeated."""

import functools

import numpy as np
import pytest

from models.balancer import BalancerConfig
from models.closed_loop import default_encoder, default_plant, run_closed_loop
from models.cylinder import cylinder_tables
from models.data_quality import QualityConfig, step_around, unresponsive
from models.engine_data import load_engine
from models.errors import ModelError
from models.faults import FaultyPlant, InjectorFault, LoadStep, fuel_factors

ENGINE = load_engine("w7l32")
A = ENGINE.injector_rate_kg_s * cylinder_tables(ENGINE, 0.5).work_comb_J_per_kg  # eq. (17)


@functools.cache
def run(faults=(), quality=True, u_max_s=None):
    """Default case (section 5.1 plant and sensors), diagonal law, mu 0.8, 4 iterations."""
    plant = default_plant()
    cfg = BalancerConfig(
        law="diagonal",
        mu=0.8,
        a_J_per_s=A,
        n_iterations=4,
        settle_cycles=5,
        average_cycles=20,
        u_min_s=ENGINE.u_min_s,
        u_max_s=ENGINE.u_max_s if u_max_s is None else u_max_s,
    )
    return run_closed_loop(
        FaultyPlant(plant, faults) if faults else plant,
        default_encoder(),
        cfg,
        reference=False,
        quality=QualityConfig() if quality else None,
    )


def test_fuel_factors_and_the_injection_the_plant_sees():
    faults = (
        InjectorFault(2, 1.0, 0.5),
        InjectorFault(3, 1.0, 1.0, -0.1, end_s=2.0),
        LoadStep(3.0, 0.2),
    )
    np.testing.assert_allclose(fuel_factors(faults, 0.5, 4), [1, 1, 1, 1])
    np.testing.assert_allclose(fuel_factors(faults, 1.5, 4), [1, 0.5, 0.95, 1])
    np.testing.assert_allclose(fuel_factors(faults, 4.0, 4), [1.2, 0.6, 1.08, 1.2])  # drift ended
    plant = FaultyPlant(default_plant(), [InjectorFault(1, 0.0, 0.0), InjectorFault(2, 0.0, 0.5)])
    u = plant.u_nominal_s.copy()
    plant.advance(0.002, u)
    dead = ENGINE.injector_dead_time_s
    np.testing.assert_allclose(plant.u_applied_s[:2], [dead, dead + 0.5 * (u[1] - dead)])
    np.testing.assert_array_equal(plant.u_applied_s[2:], u[2:])


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: InjectorFault(0), "cylinder"),
        (lambda: InjectorFault(1, factor=-0.1), "factor"),
        (lambda: InjectorFault(1, start_s=float("nan")), "start_s"),
        (lambda: InjectorFault(1, 2.0, end_s=1.0), "end_s"),
        (lambda: LoadStep(1.0, -1.0), "fraction"),
        (lambda: FaultyPlant(default_plant(), [InjectorFault(8)]), "cylinder"),
    ],
)
def test_bad_fault_parameters_are_refused_naming_the_field(make, field):
    with pytest.raises(ModelError, match=f"^{field}: "):
        make()


@pytest.mark.slow
def test_healthy_engine_no_window_discarded_and_the_same_balancing():
    with_checks, without = run(), run(quality=False)
    assert with_checks.discarded == () and not with_checks.saturated.any()
    np.testing.assert_array_equal(with_checks.E_J, without.E_J)
    assert 1 - with_checks.std_J[-1] / with_checks.std_J[0] > 0.82


@pytest.mark.parametrize("factor", [0.0, 0.1])
@pytest.mark.slow
def test_misfiring_or_weak_cylinder_is_saturated_others_balanced_total_kept(factor):
    r = run((InjectorFault(4, 0.0, factor),))
    assert r.saturated[-1].tolist() == [False, False, False, True, False, False, False]
    k_sat = int(np.argmax(r.saturated[:, 3]))  # found after the first update
    assert k_sat == 2
    others = np.delete(r.E_J, 3, axis=1)
    assert np.std(others[-1]) < 0.3 * np.std(others[0])  # the six others balanced
    assert r.total_J[-1] == pytest.approx(r.total_J[0], rel=0.005)  # E_tot kept
    assert r.total_true_J[-1] == pytest.approx(r.total_true_J[0], rel=0.005)  # in the cylinders
    assert r.u_s[-1][3] == r.u_s[k_sat - 1][3]  # held since it was found
    without = run((InjectorFault(4, 0.0, factor),), quality=False)
    assert without.total_J[-1] < 0.95 * without.total_J[0]  # what the plain law does


@pytest.mark.slow
def test_cylinder_held_at_the_injection_limit_is_saturated_total_kept():
    u_max = 5.2e-3  # a 50 % injector needs about 8.9 ms at this load
    r = run((InjectorFault(4, 0.0, 0.5),), u_max_s=u_max)
    assert r.bound[1][3] and r.u_s[-1][3] == pytest.approx(u_max)
    assert r.saturated[-1].tolist() == [False, False, False, True, False, False, False]
    others = np.delete(r.E_J, 3, axis=1)
    assert np.std(others[-1]) < 0.3 * np.std(others[0])
    assert r.total_J[-1] == pytest.approx(r.total_J[0], rel=0.005)


@pytest.mark.slow
def test_load_step_during_a_measurement_discards_it_and_measures_again():
    r = run((LoadStep(4.0, 0.1),))
    first = r.discarded[0]
    assert first[0] == 0 and first[1] < 4.0 < first[2] and first[3].startswith("not steady")
    assert r.window_s[0][0] > first[2]  # E(0) measured after the step
    assert all(d[0] == 0 for d in r.discarded)  # before the first update only
    np.testing.assert_array_equal(r.u_s[0], default_plant().u_nominal_s)  # held meanwhile
    assert 1 - r.std_J[-1] / r.std_J[0] > 0.82


@pytest.mark.slow
def test_injector_drift_is_seen_waited_out_and_compensated():
    drift = InjectorFault(2, 6.0, 1.0, -0.02, end_s=7.5)  # -3 % on cylinder 2 in 1.5 s
    r, healthy = run((drift,)), run()
    assert r.discarded and all(d[3].startswith("not steady") for d in r.discarded)
    assert any(d[1] < 7.5 and d[2] > 6.0 for d in r.discarded)
    assert not r.saturated.any()
    assert 1 - r.std_J[-1] / r.std_J[0] > 0.8
    # cylinder 2 ends with more injection than without the drift (it lost 3 % of its fuel;
    # the balancing compensates at the flywheel, with the coupling of its neighbours), and
    # its work as close to E_bar as the others'
    dead = ENGINE.injector_dead_time_s
    ratio = (r.u_s[-1][1] - dead) / (healthy.u_s[-1][1] - dead)
    assert 1.01 < ratio < 1.04
    assert abs(r.E_J[-1][1] - r.E_J[-1].mean()) < 3 * r.std_J[-1]


def test_unresponsive_and_step_around():
    g = np.full(4, 2.0)
    E0, E1 = np.array([10.0, 10.0, 10.0, 10.0]), np.array([10.9, 9.1, 10.0, 10.05])
    du = np.array([0.5, -0.5, 0.0, 0.5])  # expected changes 1, -1, 0, 1
    np.testing.assert_array_equal(unresponsive(E0, E1, du, g), [False, False, False, True])
    step = step_around(np.array([0.1, -0.2, 0.3, 0.4]), [False, False, False, True], g, 1.2)
    assert step[3] == 0.0 and g @ step == pytest.approx(1.2)
    np.testing.assert_allclose(np.diff(step[:3]), [-0.3, 0.5])  # the law's differences kept


# ---------------------------------------------------------------- scenarios and command line


@pytest.mark.slow
def test_fault_scenario_runs_and_reports_in_the_summary(tmp_path, capsys):
    import json

    from orchestrator.cli import main

    path = tmp_path / "misfire-short.toml"
    path.write_text(
        "[controller]\niterations = 3\nsettle_cycles = 5\naverage_cycles = 10\n"
        "mu = 0.8\n[faults]\ncylinder = 4\nfactor = 0.0\n"
    )
    out = tmp_path / "out"
    assert (
        main(
            [
                "run",
                str(path),
                "--master",
                "monolithic",
                "--out",
                str(out),
                "--quiet",
                "--no-figures",
            ]
        )
        == 0
    )
    faults = json.loads((out / "summary.json").read_text())["faults"]
    assert faults["saturated_cylinders"] == [4] and faults["saturated_from_update"] == [2]
    std = faults["std_unbalance_unsaturated_J"]
    assert std[-1] < 0.3 * std[0]
    assert all(set(d) == {"k", "start_s", "end_s", "reason"} for d in faults["discarded"])


@pytest.mark.parametrize(
    "text, message",
    [
        ("[faults]\ncylinder = 9\n", "faults.cylinder: must be 0 (none) or a cylinder 1..7, got 9"),
        ('[faults]\nsensor = "gremlins"\n', "faults.sensor: must be one of"),
        ("[faults]\nstart_s = 5.0\nend_s = 1.0\n", "faults.end_s: must be after faults.start_s"),
        ("[faults]\nfactor = -1\n", "faults.factor: must be in [0, 10], got -1"),
    ],
)
def test_bad_fault_options_are_refused_with_their_key(tmp_path, capsys, text, message):
    from orchestrator.cli import main

    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["scenarios", "--show", str(path)]) == 2
    assert message in capsys.readouterr().err


def test_faulty_plant_is_a_steppable_plant_that_forwards_only_the_interface():
    """models.stepping: the wrapper offers the plant's interface and nothing more."""
    from models.stepping import PLANT_OUTPUTS, SteppablePlant

    inner = default_plant()
    plant = FaultyPlant(inner, [InjectorFault(3, 0.0, 0.5)])
    assert isinstance(inner, SteppablePlant) and isinstance(plant, SteppablePlant)
    plant.advance(0.004, inner.u_nominal_s)
    for name in PLANT_OUTPUTS[:-2]:  # the outputs, after a step, are the wrapped plant's
        np.testing.assert_array_equal(getattr(plant, name), getattr(inner, name))
    assert plant.t == 0.004
    assert not hasattr(plant, "crank_angles")  # beyond the interface: ask plant.plant
    state = plant.get_state()
    plant.advance(0.004, inner.u_nominal_s)
    plant.set_state(state)
    assert plant.t == 0.004
