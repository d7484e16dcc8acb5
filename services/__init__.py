"""pbdlab services."""
