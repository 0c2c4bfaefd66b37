"""Benchmarks, one module per benchmark: the libraries of tools/bench_*.py and of the suite."""
