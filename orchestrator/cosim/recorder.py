"""Results of a co-simulation: chosen variables at a chosen interval.

The result is a numpy structured array with ``time`` first and one float64 field per
variable, named ``component.variable`` (fmpy's result convention: `fmpy.util.write_csv`,
`read_csv` and `plot_result` work on it; Integer, Boolean and Enumeration values are
stored as float64, exactly, an Enumeration as its item value; String values in an object
field, as Python str). Rows are at the start, every ``interval`` and at the end of the run
(the final state is always recorded, also when the interval does not divide the run or
the run ends early). With a file, every row is written and flushed as it is recorded,
in the CSV format of `fmpy.util.write_csv`, so that a crash or Ctrl-C loses nothing
already computed; `fmpy.util.read_csv(path)` reads it back.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from orchestrator.cosim.errors import InputError
from orchestrator.cosim.observer import Observer, StepView


def _csv_field(value) -> str:
    """A CSV field: a float as repr (exact), a string quoted (fmpy.util.write_csv's form)."""
    if isinstance(value, str):
        return '"' + value.replace('"', '""') + '"'
    return repr(value)


class Recorder(Observer):
    """Record ``variables`` every ``interval`` seconds of simulated time (an observer of
    the execution, `orchestrator.cosim.observer`).

    Parameters
    ----------
    variables : sequence of (component, variable)
        What to record, in column order.
    interval : float or None
        Recording interval [s], a whole multiple of the communication step;
        None records every step.
    path : path or None
        CSV file written incrementally; None keeps the result in memory only.
    """

    def __init__(self, variables, interval: float | None = None, path: str | Path | None = None):
        self.variables = tuple((str(c), str(v)) for c, v in variables)
        self.names = tuple(f"{c}.{v}" for c, v in self.variables)
        if len(set(self.names)) != len(self.names):
            raise InputError(f"recorded variables repeat: {self.names}")
        if interval is not None and not interval > 0:
            raise InputError(f"record interval = {interval!r} s; must be > 0 or None (every step)")
        self.interval = interval
        self.path = Path(path) if path is not None else None
        self.set_types(["Real"] * len(self.variables))
        self._rows: list[tuple] = []
        self._file = None
        self.every = 1
        self.step_size = None  # [s] of the run, set by `prepare`
        self.last_time = None  # time of the last row recorded

    def prepare(self, system) -> int:
        """Check the recording against ``system`` (types, interval, file); returns
        ``every``, the number of communication steps between rows."""
        self.set_types([system.variable(c, v).type for c, v in self.variables])
        self.check(system.step_size)
        self.step_size = system.step_size
        return self.every

    def start(self) -> None:
        self.open(self.step_size)

    def observe(self, view: StepView) -> None:
        """Record the row of the view's time and values (String columns asked for)."""
        if self.strings:
            strings = [view.value(*self.variables[i]) for i in self.strings]
            self.record_strings(view.time, view.values, strings)
        else:
            self.record(view.time, view.values)

    def set_types(self, types) -> None:
        """The FMI type of each recorded variable: String ones get an object field."""
        self.strings = [i for i, kind in enumerate(types) if kind == "String"]
        self.dtype = np.dtype(
            [("time", np.float64)]
            + [
                (n, object if kind == "String" else np.float64)
                for n, kind in zip(self.names, types)
            ]
        )

    def check(self, step_size: float) -> None:
        """InputError if this recording cannot be made with step ``step_size`` [s]: the
        interval is not a whole multiple of it, or the file cannot be written."""
        if self.interval is None:
            self.every = 1
        else:
            ratio = self.interval / step_size
            self.every = round(ratio)
            if self.every < 1 or abs(ratio - self.every) > 1e-9 * ratio:
                raise InputError(
                    f"record interval = {self.interval!r} s must be a whole multiple "
                    f"of the communication step {step_size!r} s"
                )
        if self.path is not None:
            folder = next((p for p in self.path.absolute().parents if p.exists()), None)
            if self.path.is_dir() or folder is None or not os.access(folder, os.W_OK):
                raise InputError(f"result file {str(self.path)!r} cannot be written")

    def open(self, step_size: float) -> None:
        """Start a recording for a run with communication step ``step_size`` [s]."""
        self.check(step_size)
        self._rows = []
        self.last_time = None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "w")
            self._file.write(",".join(f'"{n}"' for n in self.dtype.names) + "\n")
            self._file.flush()

    def record(self, time: float, values) -> None:
        """Append one row: ``time`` [s] and the values in the order of ``variables``."""
        row = (float(time), *np.asarray(values, dtype=np.float64).tolist())
        self._append(row)

    def record_strings(self, time: float, values, strings) -> None:
        """As `record`, with ``strings`` the values of the String columns in order."""
        row = [float(time), *np.asarray(values, dtype=np.float64).tolist()]
        for column, text in zip(self.strings, strings):
            row[1 + column] = text
        self._append(tuple(row))

    def _append(self, row: tuple) -> None:
        self.last_time = row[0]
        self._rows.append(row)
        if self._file is not None:
            self._file.write(",".join(map(_csv_field, row)) + "\n")
            self._file.flush()

    def close(self) -> None:
        """Close the file; the rows stay available through :meth:`result`."""
        if self._file is not None:
            self._file.close()
            self._file = None

    def result(self) -> np.ndarray:
        """The rows recorded so far as a structured array (``time`` first)."""
        return np.array(self._rows, dtype=self.dtype)
