"""Results of a co-simulation: chosen variables at a chosen interval.

The result is a numpy structured array with ``time`` first and one float64 field per
variable, named ``component.variable`` (fmpy's result convention: `fmpy.util.write_csv`,
`read_csv` and `plot_result` work on it; Integer and Boolean values are stored as
float64, exactly). With a file, every row is written and flushed as it is recorded,
in the CSV format of `fmpy.util.write_csv`, so that a crash or Ctrl-C loses nothing
already computed; `fmpy.util.read_csv(path)` reads it back.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from orchestrator.cosim.errors import InputError


class Recorder:
    """Record ``variables`` every ``interval`` seconds of simulated time.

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
        self.dtype = np.dtype([("time", np.float64)] + [(n, np.float64) for n in self.names])
        self._rows: list[tuple] = []
        self._file = None
        self.every = 1

    def open(self, step_size: float) -> None:
        """Start a recording for a run with communication step ``step_size`` [s]."""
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
        self._rows = []
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "w")
            self._file.write(",".join(f'"{n}"' for n in self.dtype.names) + "\n")
            self._file.flush()

    def wants(self, step_index: int) -> bool:
        """True if communication point number ``step_index`` (0 = start) is recorded."""
        return step_index % self.every == 0

    def record(self, time: float, values) -> None:
        """Append one row: ``time`` [s] and the values in the order of ``variables``."""
        row = (float(time), *np.asarray(values, dtype=np.float64).tolist())
        self._rows.append(row)
        if self._file is not None:
            self._file.write(",".join(map(repr, row)) + "\n")
            self._file.flush()

    def close(self) -> None:
        """Close the file; the rows stay available through :meth:`result`."""
        if self._file is not None:
            self._file.close()
            self._file = None

    def result(self) -> np.ndarray:
        """The rows recorded so far as a structured array (``time`` first)."""
        return np.array(self._rows, dtype=self.dtype)
