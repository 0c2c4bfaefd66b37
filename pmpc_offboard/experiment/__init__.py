"""In-process experiments: the simulator's plant and autopilot stepped directly, no MAVLink.

This is the one package that joins ``sim_bridge`` (the plant) and ``pmpc_offboard.algorithm``.
"""
