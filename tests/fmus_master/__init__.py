"""Small pythonfmu FMUs for the master's tests, and a helper that builds them."""

from pathlib import Path

from pythonfmu.builder import FmuBuilder

HERE = Path(__file__).resolve().parent
SCRIPTS = {"ramp": "mt_ramp.py", "gain": "mt_gain.py", "integrator": "mt_integrator.py"}


def build_test_fmus(dest) -> dict[str, Path]:
    """Build every test FMU into ``dest``; returns short name -> .fmu path."""
    return {
        key: Path(FmuBuilder.build_FMU(HERE / script, dest=dest)) for key, script in SCRIPTS.items()
    }
