"""Exceptions of the co-simulation master."""


class InputError(ValueError):
    """A user input (scenario, system, command line) is invalid: exit status 2."""


class CosimError(RuntimeError):
    """A co-simulation failed (FMU status, NaN, exception): exit status 1."""
