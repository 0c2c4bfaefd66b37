"""The simulator's MAVLink edge: links, peers, telemetry, protocols and the asyncio vehicle."""
