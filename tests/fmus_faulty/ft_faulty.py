"""Test FMU that misbehaves on request: y = x advanced by u, with a fault at ``fail_at``.

``mode`` (Integer parameter), from the first step that ends after ``fail_at`` [s]:
0 none, 1 do_step returns False (fmi2Discard), 2 do_step raises (pythonfmu reports
fmi2Fatal), 3 the output becomes NaN, 4 fmi2GetReal raises, 5 every step sleeps
``sleep_s`` (a slow FMU, for the signal tests). Every lifecycle call is appended to the
file ``trace`` (if set), so that a test can check that the master terminated the FMU.
"""

import ctypes
import time

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String


class FtFaulty(Fmi2Slave):
    """A misbehaving FMU (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._hosted = "logger" in kwargs
        self.mode = 0
        self.fail_at = 1e300
        self.sleep_s = 0.0
        self.trace = ""
        self.u = 1.0
        self.y = 0.0
        self._failing = False
        self.register_variable(
            Integer("mode", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed)
        )
        self.register_variable(
            Real("fail_at", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed)
        )
        self.register_variable(
            Real("sleep_s", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed)
        )
        self.register_variable(
            String("trace", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed)
        )
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def _note(self, what):
        if self.trace:
            with open(self.trace, "a") as f:
                f.write(what + "\n")

    def _raise(self, message):
        # pythonfmu 0.7.0 releases its references twice after an exception (see
        # fmus/adapter.py: fmi_entry); one extra reference keeps the host alive
        if self._hosted:
            for obj in (self, type(self), self.log_queue):
                ctypes.pythonapi.Py_IncRef(ctypes.py_object(obj))
        raise RuntimeError(message)

    def exit_initialization_mode(self):
        self._note("exit_initialization_mode")

    def do_step(self, current_time, step_size):
        if current_time + step_size > self.fail_at + 1e-12:
            self._failing = True
            if self.mode == 1:
                return False
            if self.mode == 2:
                self._raise(f"injected fault in do_step at t = {current_time}")
            if self.mode == 3:
                self.y = float("nan")
                return True
        if self.mode == 5:
            time.sleep(self.sleep_s)
        self.y += step_size * self.u
        return True

    def get_real(self, vrs):
        if self.mode == 4 and self._failing:
            self._raise("injected fault in get_real")
        return super().get_real(vrs)

    def terminate(self):
        self._note("terminate")
