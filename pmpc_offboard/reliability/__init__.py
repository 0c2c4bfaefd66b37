"""Reliability tooling: fault injection, fuzzing, soaks and restarts (never on the flight path)."""
