"""Runs the learner away from the control tick (the pure core's training seam, filled in)."""
