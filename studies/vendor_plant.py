"""Bring your own plant: the vendor-style six-cylinder plant (tests/vendor_six) balanced
from its scenario file alone, with the default controller settings.

Prints, per case and master, the true-work spread std/mean (k = 0 -> 4) and its reduction
beside the estimate's, the largest fmpy - libcosim difference of E and E_true per
iteration in % of E_bar, and the time the sensitivity measurement adds to a run: the same
run measuring dE/du on the plant and reusing the measured sensitivity.json
(``--sensitivity``), and, less noisy, the measurement's own wall and simulated time
against the balancing's in the same run.

Cases: ``stiff`` (the plant's crankshaft x100 and the scenario's
crankshaft_stiffness_factor = 100: the flywheel estimate is unbiased) and ``flexible``
(W6L32's own shaft: the estimate is biased per cylinder, issue 13, and the true spread it
leaves is shown, not hidden).

    python studies/vendor_plant.py [--cases stiff flexible]
"""

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # the test plant's builder
from orchestrator.cli import main as powerbalance  # noqa: E402
from tests.vendor_six import HERE, build_vendor_six  # noqa: E402

STIFFNESS = {"stiff": 100.0, "flexible": 1.0}


def _scenario(folder: Path, fmu: Path, stiffness: float) -> Path:
    text = (HERE / "vendor_six.toml").read_text(encoding="utf-8")
    text = text.replace('path = "VendorSix.fmu"', f'path = "{fmu}"')
    if stiffness != 1.0:
        text = text.replace(
            'data = "w6l32"', f'data = "w6l32"\ncrankshaft_stiffness_factor = {stiffness}'
        )
    path = folder / "vendor_six.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _run(scenario: Path, out: Path, master: str, *extra) -> tuple[dict, float]:
    start = time.perf_counter()
    code = powerbalance(
        ["run", str(scenario), "--master", master, "--out", str(out), "--quiet", "--no-figures"]
        + list(extra)
    )
    wall = time.perf_counter() - start
    if code != 0:
        raise SystemExit(f"{scenario} in {master}: exit {code}")
    return json.loads((out / "summary.json").read_text()), wall


def _spread(values) -> float:
    v = np.asarray(values)
    return float(np.std(v) / np.mean(v))


def _row(case: str, label: str, s: dict, wall: float) -> None:
    its = s["iterations"]
    true = [_spread(it["E_true_J"]) for it in its]
    est = [_spread(it["E_J"]) for it in its]
    print(
        f"{case:<9} {label:<22} {true[0]:>7.2%} -> {true[-1]:>6.2%} {1 - true[-1] / true[0]:>8.1%} "
        f"{est[0]:>7.2%} -> {est[-1]:>6.2%} {1 - est[-1] / est[0]:>8.1%} {wall:>8.1f}"
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=list(STIFFNESS), choices=list(STIFFNESS))
    args = ap.parse_args(argv)
    print(
        f"{'case':<9} {'run':<22} {'true spread k=0 -> 4':>20} {'true red.':>8} "
        f"{'E spread k=0 -> 4':>18} {'E red.':>8} {'wall [s]':>8}"
    )
    with tempfile.TemporaryDirectory(prefix="vendor-plant-") as tmp:
        tmp = Path(tmp)
        notes = []
        for case in args.cases:
            folder = tmp / case
            folder.mkdir()
            fmu = build_vendor_six(folder, stiffness_factor=STIFFNESS[case])
            scenario = _scenario(folder, fmu, STIFFNESS[case])
            fm, wall_m = _run(scenario, folder / "fmpy", "fmpy")
            _row(case, "fmpy, measuring dE/du", fm, wall_m)
            sens_file = folder / "fmpy" / "sensitivity.json"
            reuse, wall_r = _run(
                scenario, folder / "reuse", "fmpy", "--sensitivity", str(sens_file)
            )
            _row(case, "fmpy, reusing the file", reuse, wall_r)
            lc, wall_l = _run(scenario, folder / "libcosim", "libcosim")
            _row(case, "libcosim, measuring", lc, wall_l)
            E_bar = np.mean(fm["iterations"][0]["E_true_J"])
            diff = max(
                np.max(np.abs(np.subtract(a[key], b[key]))) / E_bar
                for a, b in zip(fm["iterations"], lc["iterations"])
                for key in ("E_J", "E_true_J")
            )
            sens = json.loads(sens_file.read_text())
            notes.append(
                f"{case}: fmpy vs libcosim, largest |dE|, |dE_true| over the iterations "
                f"{diff:.2e} of E_bar; measurement ({sens['scheme']}, {sens['windows']} windows "
                f"of {sens['settle_cycles']} + {sens['cycles_per_window']} cycles): "
                f"{sens['simulated_s']:.1f} s simulated in {sens['wall_s']:.2f} s, in the same run "
                f"as the balancing's {fm['simulated_time_s']:.1f} s simulated in "
                f"{fm['wall_time_s']:.1f} s: +{sens['simulated_s'] / fm['simulated_time_s']:.1%} "
                f"simulated, +{sens['wall_s'] / fm['wall_time_s']:.1%} wall; end to end "
                f"(noisy, separate runs) measuring {wall_m:.1f} s, reusing {wall_r:.1f} s; "
                f"a = {sens['a_J_per_unit']:.5g} J per unit of "
                f"fuel index (true work: {sens['a_true_J_per_unit']:.5g})"
            )
        print()
        print("\n".join(notes))


if __name__ == "__main__":
    main()
