"""sim_bridge: a loopback multicopter that speaks MAVLink like PX4 (physics, autopilot, front end)."""
