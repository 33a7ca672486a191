"""pipeline/sim package."""
