"""FMI 2.0 input timing (docs/architecture.md, co-simulation contract): one system.ssp for
every master, each FMU alone with its start values, a plant that reports zero speed until
its first step."""

import json

import numpy as np
import pytest
from fmpy import simulate_fmu

from models.sensors import Encoder, EncoderConfig, Events
from orchestrator.cli import main
from orchestrator.cosim.execution import simulate
from orchestrator.cosim.libcosim import run_libcosim
from orchestrator.cosim.ssp import read_ssp, write_ssp
from orchestrator.default_system import default_system
from orchestrator.run_record import iterations_from_record
from tests.fmus_late import build_late_plant
from tests.fmus_late.lt_late_shaft import shaft

SCENARIO = """
description = "two iterations, few cycles (test)"
[controller]
iterations = 2
settle_cycles = 1
average_cycles = 3
[cosim]
record_interval_s = 0.02
"""
N_CYL = 7
H = 0.004
STOP = 0.8  # [s] five cycles: the balancer settles three and starts measuring


def _run(tmp_path, master):
    scenario = tmp_path / "timing.toml"
    scenario.write_text(SCENARIO)
    out = tmp_path / master
    assert main(["run", str(scenario), "--out", str(out), "--master", master, "--quiet"]) == 0
    return out, json.loads((out / "summary.json").read_text())


@pytest.mark.slow
def test_the_default_runs_system_ssp_runs_unchanged_in_libcosim_with_the_same_E(tmp_path):
    """`powerbalance run` (fmpy, Gauss-Seidel) writes system.ssp; libcosim (Jacobi) runs that
    file as it is and gives the run's E_n (asked: within 0.5 % of E_bar; the plant's
    shaft_time makes the event times the same in both, so they agree to rounding), and the
    monolithic reference gives the fmpy run's numbers bit for bit."""
    out, fmpy_run = _run(tmp_path, "fmpy")
    system = read_ssp(out / "system.ssp")
    assert system.algorithm == "gauss-seidel"
    assert not any("inputs_at_step_end" in c.parameters for c in system.components)
    record = [("balancer", f"{p}[{i}]") for p in ("E", "u") for i in range(1, N_CYL + 1)]
    record += [("balancer", "iteration"), ("balancer", "state")]
    data = run_libcosim(out / "system.ssp", record, None, system.stop_time)
    E_lib, _, u_lib, _, _ = iterations_from_record(data, N_CYL, 2)
    E_run = np.array([it["E_J"] for it in fmpy_run["iterations"]])
    assert np.ptp(E_run[0]) > 0.05 * E_run[0].mean()  # unequal cylinders to balance
    assert np.max(np.abs(E_lib - E_run)) < 0.005 * E_run.mean()
    np.testing.assert_allclose(E_lib, E_run, rtol=1e-9)
    np.testing.assert_allclose(u_lib, [it["u"] for it in fmpy_run["iterations"]], rtol=1e-12)

    # fmpy's experimental simulate_ssp (Jacobi, every connection 0 before the first step,
    # no .ssv parameter sets: the FMUs' start values) runs the same file: 40 ticks per
    # revolution at 750 rpm over 0.5 s, but the first two steps (a zero sample)
    from fmpy.ssp.simulation import simulate_ssp

    alone = simulate_ssp(str(out / "system.ssp"), stop_time=0.5, step_size=H)
    assert (
        alone["encoders.fw_n"][:2].tolist() == [0, 0] and 240 < alone["encoders.fw_n"].sum() <= 250
    )
    assert np.all(np.abs(alone["plant.flywheel_speed"] / (750 * np.pi / 30) - 1) < 0.01)

    _, mono = _run(tmp_path, "monolithic")
    for a, b in zip(mono["iterations"], fmpy_run["iterations"]):
        assert a["E_J"] == b["E_J"] and a["u"] == b["u"] and a["E_true_J"] == b["E_true_J"]


@pytest.mark.slow
def test_each_fmu_runs_alone_in_fmpy_with_its_defaults(built_fmus):
    """fmpy simulate with start values only: the plant runs at its nominal injections, the
    encoders see a standing shaft (no events, no error), the balancer no events (settling,
    u = u0)."""
    plant = simulate_fmu(str(built_fmus["PowerBalancePlant"]), stop_time=0.5)
    w = 750 * np.pi / 30
    assert np.all(np.abs(plant["flywheel_speed"] / w - 1) < 0.01)
    assert np.all(np.abs(plant["generator_speed"] / w - 1) < 0.001)
    np.testing.assert_allclose(plant["shaft_time"], plant["time"], rtol=0, atol=1e-12)
    assert np.all(np.diff(plant["flywheel_angle"]) > 0)

    enc = simulate_fmu(str(built_fmus["PowerBalanceEncoders"]), stop_time=0.5)
    assert len(enc) > 100
    for name in enc.dtype.names[1:]:
        assert not np.any(enc[name]), name

    bal = simulate_fmu(str(built_fmus["PowerBalanceBalancer"]), stop_time=0.5)
    u = np.column_stack([bal[f"u[{i}]"] for i in range(1, N_CYL + 1)])
    assert np.all(u == u[0]) and 3e-3 < u[0, 0] < 7e-3  # the nominal injection
    assert not np.any(bal["state"]) and not np.any(bal["iteration"])


@pytest.fixture(scope="module")
def late_system(built_fmus, tmp_path_factory):
    late = build_late_plant(tmp_path_factory.mktemp("late"))
    fmus = {
        "plant": late,
        "encoders": built_fmus["PowerBalanceEncoders"],
        "balancer": built_fmus["PowerBalanceBalancer"],
    }
    return lambda algorithm: default_system(fmus, STOP, step_size=H, algorithm=algorithm)


def _events(data, ch):
    """All event times one encoder channel reported, in order, from a per-step recording."""
    times = []
    for row in data:
        times += [row[f"encoders.{ch}_t[{j}]"] for j in range(1, int(row[f"encoders.{ch}_n"]) + 1)]
    return np.array(times)


def _reference(samples):
    """models.sensors.Encoder over (time, shaft) samples, from the first one."""
    enc = Encoder(EncoderConfig(), samples[0][0], *samples[0][1])
    events = Events.concatenate(enc.update(t, *x) for t, x in samples[1:])
    return {"fw": events.flywheel_s, "gen": events.generator_s, "cam": events.cam_s}


@pytest.mark.slow
def test_a_plant_reporting_zero_speed_until_its_first_step_runs_through(late_system, tmp_path):
    """Issue 14's vendor plant: 0 rad/s and 0 rad before its first step, no shaft_time. In
    Jacobi (this master and libcosim on the same file) the encoders' first sample is that
    zero, which gives no events, and they count from the first stepped sample on, exactly
    as an encoder started there; in Gauss-Seidel they never see the zero, and the samples
    (the plant's outputs at t + h) are taken as values at t (FMI), so every event is h early."""
    record = [("encoders", f"{ch}_n") for ch in ("fw", "gen", "cam")]
    record += [("encoders", f"{ch}_t[{j}]") for ch in ("fw", "gen", "cam") for j in range(1, 9)]
    record += [("balancer", "state")]
    n = round(STOP / H)
    t = [k * 4_000_000 / 1e9 for k in range(n)]  # the masters' time points
    reached = [shaft(tk + H) for tk in t]  # the plant's outputs after its step from t_k

    jacobi = simulate(late_system("jacobi"), record=record)
    assert jacobi["encoders.fw_n"][:2].tolist() == [0, 0]
    ref = _reference([(t[k], reached[k - 1]) for k in range(1, n)])
    for ch in ("fw", "gen", "cam"):
        np.testing.assert_array_equal(_events(jacobi, ch), ref[ch])
    assert ref["fw"].size > 100 and ref["cam"].size >= 2
    assert jacobi["balancer.state"][-1] == 1  # it counted the cycles: measuring

    ssp = write_ssp(late_system("jacobi"), tmp_path / "late.ssp")
    theirs = run_libcosim(ssp, record, None, STOP)
    for ch in ("fw", "gen", "cam"):
        np.testing.assert_allclose(_events(theirs, ch), ref[ch], rtol=0, atol=1e-12)

    gauss_seidel = simulate(late_system("gauss-seidel"), record=record)
    early = _reference([(t[k], reached[k]) for k in range(n)])
    for ch in ("fw", "gen", "cam"):
        np.testing.assert_array_equal(_events(gauss_seidel, ch), early[ch])
