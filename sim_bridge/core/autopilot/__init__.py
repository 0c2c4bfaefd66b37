"""A PX4-like autopilot, pure and steppable, one module per PX4 module it mirrors.

``stack.Autopilot`` wires them and is what the simulation steps; ``commander``,
``land_detector``, ``flight_tasks``, ``navigator_hooks``, ``position_control``,
``attitude_control``, ``rate_control`` and ``control_allocation`` are PX4's modules of the same
names; ``modes``, ``params``, ``setpoints``, ``offboard`` and ``scalars`` hold what they share.
"""
