"""A generic FMI 2.0 co-simulation master on fmpy: it knows FMI, SSP and ports, no engines.

Modules, one job each:

- `system`: validated components (FMU, parameters, start values) and connections;
- `ssp`: SSP 1.0 read and write (SystemStructure.ssd, .ssv parameter sets);
- `algorithm`: connection wiring and the Gauss-Seidel and Jacobi step orders;
- `execution`: the FMU lifecycle, simulated time in integer nanoseconds, `simulate`;
- `recorder`: the rows of results at a record interval;
- `signals`: SIGINT/SIGTERM deferred across FMI calls;
- `libcosim`: the same system run by DNV's libcosim (a second, independent master);
- `atomic`: files replaced in one step;
- `errors`: `InputError` (bad input, exit 2) and `CosimError` (a failed run, exit 1).

Nothing here imports `models` or `fmus`; tool quirks of in-process Python FMUs reach the
master through one hook (`execution.set_python_fmu_hook`).
"""
