"""This process as a host of pythonfmu FMUs: the master's Python-FMU hook.

The generic master (`orchestrator.cosim`) knows no FMU tool; it asks one hook per loaded
FMU whether the FMU runs Python in this interpreter. For pythonfmu FMUs (ours and any
other maker's) the answer is yes, and the exit guard for pythonfmu 0.7.0's exit-time
use-after-free (`fmus.exit_guard`) is registered for the FMU's binary.
"""

from __future__ import annotations

from fmus.exit_guard import guard_exit, is_pythonfmu_resources
from orchestrator.cosim.execution import set_python_fmu_hook


def pythonfmu_hook(resources: str, model_identifier: str) -> bool:
    """Whether the FMU with this resources folder is a pythonfmu FMU; guard its exit if so."""
    if not is_pythonfmu_resources(resources):
        return False
    guard_exit(resources, model_identifier)
    return True


def install() -> None:
    """Make the master treat pythonfmu FMUs as in-process Python FMUs (idempotent)."""
    set_python_fmu_hook(pythonfmu_hook)


install()
