"""Decoding a co-simulation recording: per-iteration E, E_true, u and the balancer's
saturation flags from the recorded balancer and plant outputs."""

from __future__ import annotations

import numpy as np

from fmus.ports import BALANCER_STATE_CODES
from orchestrator.errors import CosimError


def iterations_from_record(data: np.ndarray, n_cyl: int, iterations: int):
    """Per-iteration E, E_true, u from a recording of the balancer and plant outputs.

    E(k) is the balancer's `E` output at the first sample after measurement k closed
    (iteration k + 1 begun, or state done); u(k) the injections during measurement k;
    E_true(k) the mean of the plant's `E_true` over measurement k (None without it).
    Returns (E, E_true, u, time the balancing was done [s], window sample masks).
    """

    code = {name: c for c, name in BALANCER_STATE_CODES.items()}
    it, state = data["balancer.iteration"].astype(int), data["balancer.state"].astype(int)
    done = np.flatnonzero(state == code["done"])
    if done.size == 0:
        raise CosimError(
            f"the balancer was not done by t = {data['time'][-1]:.3f} s "
            f"(iteration {it[-1]}, state {BALANCER_STATE_CODES[state[-1]]})"
        )

    def cols(prefix):
        return np.column_stack([data[f"{prefix}[{i}]"] for i in range(1, n_cyl + 1)])

    E_out, u_out = cols("balancer.E"), cols("balancer.u")
    E_true_out = cols("plant.E_true") if "plant.E_true[1]" in data.dtype.names else None
    E, u, E_true, windows = [], [], [], []
    for k in range(iterations + 1):
        window = (it == k) & (state == code["measuring"])
        if not window.any():
            raise CosimError(f"no samples of measurement {k} in the recording")
        # the last run of measuring samples: a discarded window before it was measured again
        first = np.flatnonzero(window)
        breaks = np.flatnonzero(np.diff(first) > 1)
        if breaks.size:
            window[: first[breaks[-1] + 1]] = False
        after = np.flatnonzero((it > k) | (state == code["done"]))
        after = after[after > np.flatnonzero(window)[-1]][0]
        E.append(E_out[after])
        u.append(u_out[np.flatnonzero(window)[-1]])
        if E_true_out is not None:
            E_true.append(E_true_out[window].mean(axis=0))
        windows.append(window)
    return (
        np.array(E),
        np.array(E_true) if E_true_out is not None else None,
        np.array(u),
        float(data["time"][done[0]]),
        windows,
    )


def saturation_from_record(data: np.ndarray, n_cyl: int, n_rec: int) -> np.ndarray:
    """(n_rec, N) bool: the balancer's ``saturated`` flags as update k left them (the first
    sample of iteration k; none before the first update), as Balancer.saturated_history."""
    it = data["balancer.iteration"].astype(int)
    flags = np.column_stack([data[f"balancer.saturated[{i}]"] for i in range(1, n_cyl + 1)]) != 0
    out = np.zeros((n_rec, n_cyl), dtype=bool)
    for k in range(1, n_rec):
        out[k] = flags[np.flatnonzero(it >= k)[0]]
    return out
