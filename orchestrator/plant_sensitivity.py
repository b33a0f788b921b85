"""The balancer's sensitivity dE/du measured on a vendor plant FMU, before balancing.

The plant runs alone in the generic master (orchestrator.vendor_plant.PlantAlone); after
``measure_settle_cycles`` each window of ``measure_cycles`` cycles is read through the same
sensor and estimator models the balancer uses (models.sensors.encode_trajectory,
models.estimator.estimate_work), so that the sensitivity is that of the balancer's E.

Schemes (forward differences, one settled window each):

- diagonal law, eq. (17): two windows, at u0 and with every cylinder's command raised by
  du = measure_step (u0 - zero_fuel) together. With every cylinder stepped alike the work
  the estimator moves between neighbours cancels, so a = mean_n (dE_n / du_n) is the
  diagonal dE_n/du_n of eq. (17) (the paper's a = k W_comb for our plant).
- full-A (eq. (14)) and frequency (section 4): N + 1 windows, one cylinder at a time
  (models.sensitivity.identify_by_perturbation): A (N, N) and the order sensitivity.

The result goes to the results folder as ``sensitivity.json`` (what was measured, the
windows' E, how long it took) and is reused with ``--sensitivity FILE`` or
``plant_fmu.sensitivity``.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from models.sensitivity import identify_by_perturbation
from models.sensors import encode_trajectory
from orchestrator.cosim.atomic import atomic_write
from orchestrator.errors import InputError
from orchestrator.results import SENSITIVITY
from orchestrator.run_orders import estimate_from_cam
from orchestrator.vendor_plant import PlantAlone

FILE = SENSITIVITY
SCHEMES = {"diagonal": "common step", "full-A": "one cylinder at a time"}
SCHEMES["frequency"] = SCHEMES["full-A"]


@dataclass(frozen=True)
class PlantSensitivity:
    """A measured (or reused) sensitivity of the balancer's E to its command u.

    a_J_per_unit : diagonal dE_n/du_n for eq. (17) [J per unit of the command].
    A_J_per_unit : (N, N) dE_m/du_n or None (diagonal scheme).
    S_orders_re, S_orders_im : (K + 1, N) dM_hat(k)/du_n [N m per unit], or None.
    a_true_J_per_unit : the same as a from the plant's true work (if mapped), or None.
    u0, du : operating point and perturbation per cylinder [command_unit].
    E_windows_J, E_true_windows_J : E (and true work) of every window [J].
    simulated_s, wall_s : simulated and wall time the measurement took [s].
    """

    command: str
    command_unit: str
    scheme: str
    a_J_per_unit: float
    A_J_per_unit: list | None
    S_orders_re: list | None
    S_orders_im: list | None
    a_true_J_per_unit: float | None
    u0: list
    du: list
    windows: int
    settle_cycles: int
    cycles_per_window: int
    E_windows_J: list
    E_true_windows_J: list | None
    simulated_s: float
    wall_s: float

    @property
    def A(self) -> np.ndarray | None:
        return None if self.A_J_per_unit is None else np.asarray(self.A_J_per_unit)

    @property
    def S_orders(self) -> np.ndarray | None:
        if self.S_orders_re is None:
            return None
        return np.asarray(self.S_orders_re) + 1j * np.asarray(self.S_orders_im)

    def write(self, folder: Path) -> Path:
        text = json.dumps(asdict(self), indent=1) + "\n"
        return atomic_write(Path(folder) / FILE, lambda p: p.write_text(text, encoding="utf-8"))

    def summary(self, reused=None) -> dict:
        """The `sensitivity` entry of summary.json: what was measured (a, or A one cylinder
        at a time), its value, how and how long (the measurement's simulated and wall time
        [s]), or the file it was reused from (then the times are those of that run)."""
        return {
            "source": f"reused from {reused}" if reused else "measured on the plant",
            "measured": "a" if self.A_J_per_unit is None else "A",
            "scheme": self.scheme,
            "command": self.command,
            "command_unit": self.command_unit,
            "a_J_per_unit": self.a_J_per_unit,
            "a_true_J_per_unit": self.a_true_J_per_unit,
            "A_J_per_unit": self.A_J_per_unit,
            "windows": self.windows,
            "settle_cycles": self.settle_cycles,
            "cycles_per_window": self.cycles_per_window,
            "simulated_s": self.simulated_s,
            "wall_s": self.wall_s,
        }


def read_sensitivity(path, method: str, n_cyl: int, command: str, unit: str) -> PlantSensitivity:
    """A sensitivity.json written by an earlier run, checked against this run (InputError
    naming the file and the field otherwise)."""
    path = Path(path)
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
        s = PlantSensitivity(**raw)
        a, n = float(s.a_J_per_unit), len(s.u0)
        for name, value, shape in (("A_J_per_unit", s.A, (n, n)), ("S_orders", s.S_orders, None)):
            if value is not None and (
                value.ndim != 2 or value.shape[1] != n or shape not in (None, value.shape)
            ):
                raise ValueError(f"{name} has shape {value.shape} for {n} cylinders")
    except (OSError, ValueError, TypeError) as exc:
        raise InputError(f"sensitivity file {path}: not a {FILE} of a run ({exc})") from None
    if (s.command, s.command_unit) != (command, unit):
        raise InputError(
            f"sensitivity file {path}: command {s.command!r} [{s.command_unit}]; this run "
            f"commands {command!r} [{unit}]"
        )
    if len(s.u0) != n_cyl:
        raise InputError(
            f"sensitivity file {path}: u0 has {len(s.u0)} cylinders; the engine {n_cyl}"
        )
    if not (np.isfinite(a) and a > 0):
        raise InputError(f"sensitivity file {path}: a_J_per_unit = {s.a_J_per_unit!r}; must be > 0")
    if method != "diagonal" and s.A is None:
        raise InputError(
            f"sensitivity file {path}: scheme {s.scheme!r} has no A; controller.method = "
            f"{method!r} needs one measured one cylinder at a time"
        )
    return s


def measure_sensitivity(case, plant, step_s: float) -> PlantSensitivity:
    """Measure the balancer's sensitivity on the vendor plant (see the module docstring)."""
    pf, method = case.scenario.plant_fmu, case.scenario.controller.method
    e, n = case.engine, plant.n_cyl
    settle, cycles = pf.measure_settle_cycles, pf.measure_cycles
    per_window = (settle + cycles + 2) * e.cycle_s
    count = 2 if method == "diagonal" else n + 1
    start = time.perf_counter()
    windows_E, windows_T = [], []
    with PlantAlone(plant, step_s, (count * per_window + 2 * step_s)) as run:
        run.run(step_s)  # what a plant outputs before its first step is not a sample

        def measure(u):
            run.command(u)
            run.run(settle * e.cycle_s)
            t0 = run.time
            run.run((cycles + 2) * e.cycle_s)
            t, *shaft, work = run.shaft()
            keep = t >= t0 - 2 * step_s
            ev = encode_trajectory(case.encoder, t[keep], *(x[keep] for x in shaft))
            est = estimate_from_cam(case, ev, int(np.searchsorted(ev.cam_s, t0)), cycles)
            E_true = None if work is None else work[keep][t[keep] >= t0].mean(axis=0)
            windows_E.append(np.asarray(est.E_J))
            windows_T.append(E_true)
            return est.E_J, est.torque_orders, E_true

        u0 = plant.u0
        if method == "diagonal":
            du = pf.measure_step * (u0 - plant.zero_fuel)
            E0, _, T0 = measure(u0)
            E1, _, T1 = measure(u0 + du)
            a = float(np.mean((np.asarray(E1) - E0) / du))
            a_true = None if T0 is None else float(np.mean((T1 - T0) / du))
            A = S = None
        else:
            rel = pf.measure_step * float(np.mean(1 - plant.zero_fuel / u0))
            sens = identify_by_perturbation(measure, u0, rel, central=False)
            du, A, S = sens.du_s, sens.A_J_per_s, sens.S_orders
            a = float(np.mean(np.diag(A)))
            a_true = (
                None
                if sens.A_true_J_per_s is None
                else float(np.mean(np.diag(sens.A_true_J_per_s)))
            )
        simulated = run.time
    if not (np.isfinite(a) and a > 0):
        raise InputError(
            f"plant_fmu: the measured sensitivity dE/du = {a:g} J per {plant.command_unit} is "
            "not positive: more fuel did not give more work (check the u[n] map, its unit "
            "and plant_fmu.zero_fuel, or raise plant_fmu.measure_step)"
        )
    return PlantSensitivity(
        plant.command,
        plant.command_unit,
        SCHEMES[method],
        a,
        None if A is None else np.asarray(A).tolist(),
        None if S is None else np.real(S).tolist(),
        None if S is None else np.imag(S).tolist(),
        a_true,
        u0.tolist(),
        np.asarray(du).tolist(),
        count,
        settle,
        cycles,
        [x.tolist() for x in windows_E],
        None if windows_T[0] is None else [x.tolist() for x in windows_T],
        float(simulated),
        time.perf_counter() - start,
    )


def describe_file(folder: Path, reused=None) -> str:
    """One line on the sensitivity.json in a results folder: what was measured, how long."""
    s = json.loads((Path(folder) / FILE).read_text(encoding="utf-8"))
    how = (
        f"reused from {reused}"
        if reused
        else f"measured on the plant: {s['scheme']}, {s['windows']} windows of "
        f"{s['settle_cycles']} + {s['cycles_per_window']} cycles, "
        f"{s['simulated_s']:.1f} s simulated in {s['wall_s']:.1f} s"
    )
    true, unit = s["a_true_J_per_unit"], s["command_unit"]
    return (
        f"sensitivity dE/du = {s['a_J_per_unit']:.5g} J per {'unit' if unit == '1' else unit} of "
        f"{s['command']}" + ("" if true is None else f" (true work: {true:.5g})") + f", {how}"
    )
