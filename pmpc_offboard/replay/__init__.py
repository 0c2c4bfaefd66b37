"""replay layer of pmpc-offboard (see DESIGN.md)."""
