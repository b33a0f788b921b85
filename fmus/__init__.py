"""Thin pythonfmu adapters over `models` and the build of the .fmu files."""
