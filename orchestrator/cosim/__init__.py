"""A generic FMI 2.0 co-simulation master on fmpy: it knows FMI, SSP and ports, no engines.

Modules, one job each:

- `system`: validated components (FMU, parameters, start values) and connections;
- `values`: which variables may be set, and the checked value to set (types, int32, min/max);
- `ssp`: SSP 1.0 read and write (SystemStructure.ssd, .ssv parameter sets);
- `algorithm`: connection wiring and the Gauss-Seidel and Jacobi step orders;
- `timegrid`: the communication points (exact rational ticks, a shorter last step);
- `slave`: one FMU instance: its FMI calls, the FMI 2.0 state machine, its log messages;
- `execution`: the run: lifecycle of all FMUs, stepping, `simulate`;
- `observer`: the observer hook (a read-only view after each step) and stop predicates;
- `recorder`: the rows of results at a record interval (an observer);
- `signals`: SIGINT/SIGTERM deferred across FMI calls;
- `libcosim`: the same system run by DNV's libcosim (a second, independent master);
- `atomic`: files replaced in one step;
- `errors`: `InputError` (bad input, exit 2) and `CosimError` (a failed run, exit 1).

Nothing here imports `models` or `fmus`; tool quirks of in-process Python FMUs reach the
master through one hook (`slave.set_python_fmu_hook`). The public API is described in
docs/master-api.md.
"""
