"""The simulator's pure core: plant, scenario, PX4-like autopilot and navigator, stepped in time.

Nothing here does I/O or reads a clock (``tests/test_purity.py`` checks every module): the
MAVLink edge (``sim_bridge.mavlink``) and the in-process experiments drive it with simulation time.
"""
