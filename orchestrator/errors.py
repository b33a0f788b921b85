"""Exceptions of the orchestrator package: those of the master (`orchestrator.cosim.errors`)."""

from orchestrator.cosim.errors import CosimError, InputError

__all__ = ["CosimError", "InputError"]
