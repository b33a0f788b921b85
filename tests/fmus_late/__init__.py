"""A pythonfmu plant that reports zero speed and angle until its first step, and its build."""

from pathlib import Path

from pythonfmu.builder import FmuBuilder

HERE = Path(__file__).resolve().parent


def build_late_plant(dest) -> Path:
    """Build the test plant FMU ``LtLateShaft`` into ``dest``; returns its path."""
    return Path(FmuBuilder.build_FMU(HERE / "lt_late_shaft.py", dest=dest))
