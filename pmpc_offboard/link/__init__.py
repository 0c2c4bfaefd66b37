"""The MAVLink edge: transport, signing, codec, PX4 client, tlog records and unchecked test frames.

With the simulator's own MAVLink front end, the only code that imports pymavlink.
"""
