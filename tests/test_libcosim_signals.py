"""libcosim runs stop on SIGINT and SIGTERM within a second and keep their rows (issue 17,
item 4): orchestrator.cosim.libcosim steps in chunks and records as it goes."""

import json
import re
import signal
import time

import numpy as np
import pytest
from fmpy.util import read_csv

from tests.test_cosim_faults import LONG, _powerbalance


@pytest.mark.slow
@pytest.mark.parametrize("signum, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_libcosim_run_stops_within_a_second_and_keeps_its_rows(
    signum, status, tmp_path, tmp_path_factory
):
    out, log = tmp_path / "results", tmp_path / "stderr.txt"
    (tmp_path / "long.toml").write_text(LONG)
    proc = _powerbalance(
        [tmp_path / "long.toml", "--out", out, "--master", "libcosim"], tmp_path_factory, log
    )
    deadline = time.monotonic() + 180
    while not any(
        float(t) >= 2 for t in re.findall(r"([\d.]+)/[\d.]+ s simulated", log.read_text())
    ):
        assert proc.poll() is None and time.monotonic() < deadline, log.read_text()
        time.sleep(0.05)
    sent = time.monotonic()
    proc.send_signal(signum)
    assert proc.wait(timeout=60) == status, log.read_text()
    assert time.monotonic() - sent < 2.0  # stepping stops within a chunk; the rest is writing
    assert "Traceback" not in log.read_text()
    failure = json.loads((out / "failure.json").read_text())
    rows = read_csv(out / "timeseries.partial.csv")
    assert failure["kind"] == "interrupted" and len(rows) == failure["rows"]
    assert rows["time"][-1] >= 2.0 and np.all(np.diff(rows["time"]) > 0)
