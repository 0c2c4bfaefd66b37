"""service layer of pmpc-offboard (docs/design.md)."""
