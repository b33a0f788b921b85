"""Engine-variant files: an engine TOML with another speed or a stiffer crankshaft, written
into the run's temporary folder (never beside the user's files) so that the FMUs (which
bundle an engine file) and the monolithic run use the same data."""

from __future__ import annotations

import tomllib
from pathlib import Path

from models.file_names import name_problem
from orchestrator.errors import InputError
from orchestrator.toml_text import toml_value


def write_engine_variant(
    source: Path,
    speed_rpm: float | None,
    stiffness_factor: float,
    folder: Path,
    command_range: tuple[float, float] | None = None,
) -> Path:
    """Write the engine TOML `source` into `folder` with `speed_rpm` (None: unchanged) and the
    crankshaft segment stiffnesses multiplied by `stiffness_factor`; its path.

    `command_range` (min, max): the range the balancer may command, written as the
    injector's u_min_s, u_max_s, which the balancer FMU takes as its limits (a vendor
    plant's command in its own SI unit: a fraction, a rack position).

    `source` is an engine file that `models.engine_data.load_engine` accepted (its name is
    a safe file name, `models.file_names`); the variant's name is checked again, so that
    the file is written into `folder` and nowhere else."""
    raw = tomllib.loads(source.read_text(encoding="utf-8"))
    suffix = []
    if command_range is not None:
        raw["injector"]["u_min_s"], raw["injector"]["u_max_s"] = map(float, command_range)
        suffix.append("cmd")
    if speed_rpm is not None:
        raw["engine"]["speed_rpm"] = speed_rpm
        suffix.append(f"{speed_rpm:g}rpm")
    if stiffness_factor != 1.0:
        f = stiffness_factor
        raw["shaft"]["stiffness_Nm_rad"] = [k * f for k in raw["shaft"]["stiffness_Nm_rad"]]
        suffix.append(f"stiff{f:g}")
    raw["engine"]["name"] = "-".join([raw["engine"]["name"]] + suffix)
    problem = name_problem(raw["engine"]["name"])
    if problem:
        raise InputError(f"{source}: engine.name: {problem}")
    path = Path(folder) / f"{raw['engine']['name']}.toml"
    path.write_text(
        "".join(
            f"[{name}]\n" + "".join(f"{k} = {toml_value(v)}\n" for k, v in table.items()) + "\n"
            for name, table in raw.items()
        ),
        encoding="utf-8",
    )
    return path
