"""rock_susceptibility."""
