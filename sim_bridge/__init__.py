"""sim_bridge: a loopback multicopter speaking MAVLink like PX4 (physics, autopilot, front end)."""
