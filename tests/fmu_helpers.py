"""Shared helpers of the FMU tests: fmpy slaves with captured logs, port names, shaft inputs.

The session fixture `built_fmus` that builds the FMUs once is in tests/conftest.py.
"""

from __future__ import annotations

from ctypes import byref

import numpy as np
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from fmpy.logging import addLoggerProxy

_EXTRACTED: dict = {}
_MESSAGES: dict[str, list] = {}


def _collect(env, name, status, category, message):
    _MESSAGES.setdefault(name.decode(), []).append((status, message.decode()))


# One callbacks structure for the whole session. fmpy's C logger proxy keeps a single
# process-wide pointer to the last logger installed: a per-instance logger that is freed
# later leaves that pointer dangling and the next FMU message crashes the process.
_CALLBACKS = fmi2CallbackFunctions()
_LOGGER = fmi2CallbackLoggerTYPE(_collect)
_CALLBACKS.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
_CALLBACKS.freeMemory = fmi2CallbackFreeMemoryTYPE(free)


class Slave:
    """An fmpy FMU2Slave addressed by variable names, with its log messages collected."""

    def __init__(self, path, instance_name="instance", start_time=0.0):
        path = str(path)
        if path not in _EXTRACTED:
            _EXTRACTED[path] = (read_model_description(path), extract(path))
        self.md, unzipped = _EXTRACTED[path]
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.messages: list[tuple[int, str]] = _MESSAGES.setdefault(instance_name, [])
        self.messages.clear()
        _CALLBACKS.logger = _LOGGER  # the proxy may hold another logger by now
        addLoggerProxy(byref(_CALLBACKS))
        self.fmu = FMU2Slave(
            guid=self.md.guid,
            unzipDirectory=unzipped,
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=instance_name,
        )
        self.fmu.instantiate(callbacks=_CALLBACKS, loggingOn=True)
        self.t = start_time

    def vr(self, names):
        return [self.vars[n].valueReference for n in names]

    def set_values(self, values: dict):
        """Set variables by name, each with the setter of its FMI type."""
        for name, value in values.items():
            t = self.vars[name].type
            vr = self.vr([name])
            if t == "Real":
                self.fmu.setReal(vr, [float(value)])
            elif t == "Integer":
                self.fmu.setInteger(vr, [int(value)])
            elif t == "Boolean":
                self.fmu.setBoolean(vr, [bool(value)])
            else:
                self.fmu.setString(vr, [str(value)])

    def initialise(self, parameters=None, inputs=None):
        self.fmu.setupExperiment(startTime=self.t)
        self.set_values(parameters or {})
        self.fmu.enterInitializationMode()
        self.set_values(inputs or {})
        self.fmu.exitInitializationMode()

    def real(self, names) -> np.ndarray:
        return np.array(self.fmu.getReal(self.vr(names)))

    def integer(self, names) -> np.ndarray:
        return np.array(self.fmu.getInteger(self.vr(names)))

    def step(self, h):
        self.fmu.doStep(currentCommunicationPoint=self.t, communicationStepSize=h)
        self.t += h

    def free(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


def names(prefix, n):
    return [f"{prefix}[{i}]" for i in range(1, n + 1)]


def shaft_trajectory(t, w=78.54, ripple=0.002):
    """Smooth analytic flywheel and generator motion with half-order ripple [rad, rad/s]."""
    a = 0.5 * w
    phi_f = w * t + ripple * np.sin(a * t)
    w_f = w + ripple * a * np.cos(a * t)
    phi_g = w * t - 0.01 + 0.5 * ripple * np.sin(a * t - 0.3)
    w_g = w + 0.5 * ripple * a * np.cos(a * t - 0.3)
    return phi_f, w_f, phi_g, w_g
