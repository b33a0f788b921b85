"""Exceptions of the models package.

Messages name the field, the value and what is allowed, so that a user can fix the input.
"""


class ModelError(ValueError):
    """A parameter or data value is outside what the model allows."""


class EngineDataError(ModelError):
    """An engine data file is malformed; the message names the file and the field."""


class SimulationError(RuntimeError):
    """A simulation produced NaN, diverged or lost events; names the time and the quantity."""
