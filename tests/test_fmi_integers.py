"""Integers that cross into an FMU fit fmi2Integer (issue 17, item 2): sensors.seed above
2^31 - 1 is refused naming the key (the encoder FMU would cut it to 32 bits, so that seed
2^32 gave seed 0's numbers), and the largest seed gives the same run in fmpy and in the
monolithic master."""

import json

import pytest

from orchestrator.cli import main
from orchestrator.errors import InputError
from orchestrator.fmu_parameters import _check_integers
from orchestrator.scenario import scenario_from_dict
from orchestrator.scenario_sections import FMI_INTEGER_MAX


@pytest.mark.parametrize("seed", [2**31, 2**32, 2**63, 10**40])
def test_a_seed_beyond_the_fmi_integer_range_is_refused_naming_the_key(seed):
    with pytest.raises(InputError, match=r"sensors\.seed: must be in \[0, 2147483647\]"):
        scenario_from_dict({"sensors": {"seed": seed}})


def test_a_huge_injector_seed_is_no_overflow_traceback():
    # injectors.seed stays in the orchestrator (numpy takes any size); no float conversion
    s = scenario_from_dict({"injectors": {"spread": 0.03, "seed": 10**40}})
    assert s.injectors.seed == 10**40


def test_every_integer_fmu_parameter_is_checked_against_fmi2integer():
    ok = {"encoders": {"seed": FMI_INTEGER_MAX, "ideal": True, "x": -(2**31)}}
    _check_integers(ok)
    with pytest.raises(InputError, match=r"encoders\.seed: 2147483648 is outside"):
        _check_integers({"encoders": {"seed": FMI_INTEGER_MAX + 1}})


@pytest.mark.slow
def test_the_largest_seed_runs_alike_in_fmpy_and_monolithic(tmp_path):
    scenario = tmp_path / "seed.toml"
    scenario.write_text(
        "[controller]\niterations = 1\nsettle_cycles = 1\naverage_cycles = 2\n"
        f"[sensors]\nseed = {FMI_INTEGER_MAX}\njitter_s = 1e-6\n"
    )
    summaries = {}
    for master in ("fmpy", "monolithic"):
        out = tmp_path / master
        args = ["run", str(scenario), "--out", str(out), "--master", master]
        assert main(args + ["--quiet", "--no-figures"]) == 0
        summaries[master] = json.loads((out / "summary.json").read_text())
    a, b = (summaries[m]["iterations"][0]["E_J"] for m in ("fmpy", "monolithic"))
    assert a == pytest.approx(b, rel=1e-9)
