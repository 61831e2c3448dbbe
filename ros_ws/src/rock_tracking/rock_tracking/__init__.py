"""rock_tracking."""
