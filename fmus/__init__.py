"""Thin pythonfmu adapters over models/: one FMU per test-stand component."""
