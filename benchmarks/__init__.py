"""Benchmarks that print tables and write plots; run through ``gauge bench``."""
