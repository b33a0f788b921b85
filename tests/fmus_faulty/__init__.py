"""A pythonfmu test FMU that fails on request (see ft_faulty.py) and a helper that builds it."""

from pathlib import Path

from pythonfmu.builder import FmuBuilder

HERE = Path(__file__).resolve().parent

#: ft_faulty.py `mode` values.
MODES = {"none": 0, "discard": 1, "raise": 2, "nan": 3, "raise_in_get": 4, "slow": 5}


def build_faulty_fmu(dest) -> Path:
    """Build FtFaulty.fmu into ``dest``; returns its path."""
    return Path(FmuBuilder.build_FMU(HERE / "ft_faulty.py", dest=dest))
