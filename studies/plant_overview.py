"""The plant at a glance: cylinder plausibility, Campbell table, stationary run, imbalance signal.

    python studies/plant_overview.py [--engine w7l32] [--figure plant.png]

Prints
1. per load: fuel and injection per cycle, indicated work and efficiency, peak pressure;
2. the Campbell-style table of natural frequencies against engine orders 0.5..12;
3. a stationary 50 % load cycle: speed ripple at flywheel and generator, coupling torque,
   mean power into the grid;
4. the imbalance signal of engine-data.md: +5 % combustion fuel in cylinder 1, the 0.5
   order speed amplitude at flywheel and generator after settling (the sheet quotes about
   0.27 and 0.03 rpm for its first model).
With --figure, saves pressure traces, gas torques, speeds and the Campbell diagram.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from models.cylinder import cylinder_tables, injection_for_fuel_s
from models.engine_data import load_engine
from models.plant import Plant
from models.shaft import campbell_table

RPM = 30 / math.pi


def _cycle_record(plant, u, n_per_cycle=640):
    """Speeds, gas torques and coupling torque over one cycle at `n_per_cycle` points."""
    h = plant.engine.cycle_s / n_per_cycle
    rec = {"t": [], "phi_f": [], "w_f": [], "w_g": [], "T_cyl": [], "T_c": []}
    for _ in range(n_per_cycle):
        plant.advance(h, u)
        rec["t"].append(plant.t)
        rec["phi_f"].append(plant.flywheel_angle)
        rec["w_f"].append(plant.flywheel_speed)
        rec["w_g"].append(plant.generator_speed)
        rec["T_cyl"].append(plant.cylinder_torque_Nm)
        rec["T_c"].append(plant.shaft_torque_Nm[-1])
    return {k: np.array(v) for k, v in rec.items()}


def _half_order(speed):
    """Complex amplitude of the 0.5 engine order (one per cycle) of a speed record over one cycle."""
    return 2 * np.fft.rfft(speed)[1] / speed.size


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--engine", default="w7l32")
    ap.add_argument("--figure", default=None, help="save a figure to this path (png, pdf, ...)")
    args = ap.parse_args(argv)
    e = load_engine(args.engine)

    print(
        f"1. cylinder ({e.name}: {e.n_cyl} x {e.displacement_m3 * 1e3:.2f} L, eps {e.compression_ratio}, "
        f"friction {e.friction_torque_Nm:.0f} N m per cylinder)"
    )
    print("   load  fuel [g]  u [ms]  W_ind [kJ]  eta_ind  p_max [bar] at [deg]")
    traces = {}
    for load in (0.25, 0.5, 1.0, 1.1):
        tab = cylinder_tables(e, load)
        q = tab.fuel_ref_kg
        p = tab.p_motored_Pa + q * tab.p_comb_Pa_per_kg
        w = tab.work_motored_J + q * tab.work_comb_J_per_kg
        traces[load] = (tab.theta, p)
        print(
            f"   {load:4.2f} {q * 1e3:9.3f} {injection_for_fuel_s(q, e) * 1e3:7.2f} {w / 1e3:11.2f}"
            f" {w / (q * e.lhv_J_kg):8.3f} {p.max() / 1e5:12.1f} {math.degrees(tab.theta[p.argmax()]):6.1f}"
        )

    table = campbell_table(e)
    print("\n2. natural frequencies beside engine orders")
    print("   " + table.format().replace("\n", "\n   "))

    plant = Plant(e, 0.5)
    u = plant.u_nominal_s
    rec = _cycle_record(plant, u)
    print(
        f"\n3. stationary 50 % load cycle: flywheel {rec['w_f'].mean() * RPM:.3f} rpm, ripple "
        f"{np.ptp(rec['w_f']) * RPM:.2f} rpm p-p; generator ripple {np.ptp(rec['w_g']) * RPM:.3f} rpm p-p; "
        f"coupling torque {rec['T_c'].min() / 1e3:.1f}..{rec['T_c'].max() / 1e3:.1f} kN m; "
        f"mean power {plant.mean_power_W / 1e6:.4f} MW"
    )

    gain = np.ones(e.n_cyl)
    gain[0] = 1.05  # +5 % delivered fuel
    unbalanced = Plant(e, 0.5, injector_gain=gain)
    unbalanced.advance(20 * e.cycle_s, u)  # settle the transient
    rec_u = _cycle_record(unbalanced, u)
    d_f = abs(_half_order(rec_u["w_f"]) - _half_order(rec["w_f"])) * RPM
    d_g = abs(_half_order(rec_u["w_g"]) - _half_order(rec["w_g"])) * RPM
    print(
        f"\n4. +5 % fuel in cylinder 1 adds a 0.5-order speed amplitude of {d_f:.3f} rpm at the flywheel and "
        f"{d_g:.4f} rpm at the generator;\n   the balanced engine itself has {abs(_half_order(rec['w_f'])) * RPM:.3f}"
        f" and {abs(_half_order(rec['w_g'])) * RPM:.4f} rpm (flexible crankshaft: the cranks are not equivalent)"
    )

    if args.figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(2, 2, figsize=(11, 7.5))
        for load, (th, p) in traces.items():
            sel = (th > -math.pi) & (th < math.pi)
            ax[0, 0].plot(np.degrees(th[sel]), p[sel] / 1e5, label=f"{load:.0%} load")
        ax[0, 0].set(
            xlabel="crank angle from firing TDC [deg]",
            ylabel="cylinder pressure [bar]",
            title="single-zone pressure, double Wiebe",
        )
        ax[0, 0].legend()
        ang = np.degrees(np.mod(rec["phi_f"], 4 * math.pi))
        order = np.argsort(ang)
        ax[0, 1].plot(ang[order], rec["T_cyl"][order] / 1e3, lw=0.8)
        ax[0, 1].plot(ang[order], rec["T_cyl"][order].sum(axis=1) / 1e3, "k", lw=1.5, label="sum")
        ax[0, 1].set(
            xlabel="flywheel angle [deg]",
            ylabel="gas torque [kN m]",
            title="cylinder gas torques, 50 % load",
        )
        ax[0, 1].legend()
        t = rec["t"] - rec["t"][0]
        ax[1, 0].plot(t * 1e3, rec["w_f"] * RPM, label="flywheel")
        ax[1, 0].plot(t * 1e3, rec["w_g"] * RPM, label="generator")
        ax[1, 0].plot(t * 1e3, rec_u["w_f"] * RPM, "--", label="flywheel, +5 % fuel cyl. 1")
        ax[1, 0].set(
            xlabel="time in cycle [ms]", ylabel="speed [rpm]", title="speeds over one cycle"
        )
        ax[1, 0].legend(fontsize=8)
        rpm = np.linspace(0, 1.2 * e.speed_rpm, 50)
        for o in table.orders:
            ax[1, 1].plot(rpm, o * rpm / 60, color="0.8" if o % 1 else "0.6", lw=0.7)
        for f in table.natural_frequency_Hz[
            table.natural_frequency_Hz < 12.5 * e.speed_rpm / 60 * 1.1
        ]:
            ax[1, 1].axhline(f, color="C3", lw=1)
        ax[1, 1].axvline(e.speed_rpm, color="k", ls=":")
        ax[1, 1].set(
            xlabel="engine speed [rpm]",
            ylabel="frequency [Hz]",
            ylim=(0, 12.5 * e.speed_rpm / 60 * 1.1),
            title="Campbell diagram: orders 0.5..12, natural frequencies",
        )
        fig.tight_layout()
        fig.savefig(args.figure, dpi=110)
        print(f"\nfigure: {args.figure}")


if __name__ == "__main__":
    main()
