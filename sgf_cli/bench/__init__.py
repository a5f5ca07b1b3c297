"""Benchmarks that print tables: speed measured side by side in one run."""
