"""Missions as references: QGroundControl plans, downloaded missions, fences, paths."""
