"""The engine application (scenarios, runs, results, figures, sweeps, the command line) and,
in `orchestrator.cosim`, a generic FMI 2.0 co-simulation master."""

#: the masters a run can use: this project's fmpy master, libcosim, the models in one process
MASTERS = ("fmpy", "libcosim", "monolithic")
