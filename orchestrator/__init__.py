"""FMI co-simulation master, SSP systems, scenarios, results and the command line."""
