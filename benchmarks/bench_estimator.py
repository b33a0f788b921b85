"""Benchmark: cost of the measurement chain and of one work estimate, side by side.

Prints the time of one streaming Encoder.update (one 2 ms communication step, default
sensors), of encoding the same trajectory in one batch call, and of estimate_work on a
window of 1, 20 and 100 cycles (default engine and estimator), together with the cost
per cycle relative to the simulated cycle time (0.16 s at 750 rpm).

    python benchmarks/bench_estimator.py
"""

from __future__ import annotations

import time

import numpy as np

from models.engine_data import load_engine
from models.estimator import EstimatorConfig, estimate_work
from models.sensors import Encoder, EncoderConfig, Events, encode_trajectory


def trajectory(engine, n_cycles, h):
    w = engine.omega_rad_s
    t = np.arange(-0.1, (n_cycles + 0.6) * 4 * np.pi / w, h)
    x = 3.5 * w * t
    pf = w * t + 1e-3 * np.sin(x) + 2e-4 * np.sin(0.5 * x / 3.5)
    wf = w + 3.5 * w * 1e-3 * np.cos(x) + 0.5 * w * 2e-4 * np.cos(0.5 * x / 3.5)
    return t, pf, wf, pf - 0.08, wf


def best_of(fn, repeat=5):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main():
    engine = load_engine("w7l32")
    h = 2e-3
    cfg = EncoderConfig()
    t, pf, wf, pg, wg = trajectory(engine, 100, h)
    n_steps = t.size - 1

    def stream():
        enc = Encoder(cfg, t[0], pf[0], wf[0], pg[0], wg[0])
        return Events.concatenate(
            enc.update(*s) for s in zip(t[1:], pf[1:], wf[1:], pg[1:], wg[1:])
        )

    t_stream = best_of(stream, 2)
    t_batch = best_of(lambda: encode_trajectory(cfg, t, pf, wf, pg, wg), 3)
    print(f"Encoder.update, streaming: {t_stream / n_steps * 1e6:8.1f} us per {h * 1e3:g} ms step")
    print(
        f"encode_trajectory, batch : {t_batch / n_steps * 1e6:8.1f} us per step "
        f"(streaming / batch = {t_stream / t_batch:.1f})"
    )
    events = encode_trajectory(cfg, t, pf, wf, pg, wg)
    period = 4 * np.pi / engine.omega_rad_s
    for n in (1, 20, 100):
        window = events.between(events.cam_s[0], events.cam_s[0] + (n + 0.25) * period)
        dt = best_of(lambda: estimate_work(window, engine, EstimatorConfig(cycles=n)))
        print(
            f"estimate_work, {n:3d} cycles: {dt * 1e3:8.2f} ms ({dt / n * 1e3:.3f} ms per cycle, "
            f"{dt / (n * period) * 100:.2f} % of the simulated time)"
        )


if __name__ == "__main__":
    main()
