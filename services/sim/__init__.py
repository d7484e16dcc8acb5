"""pbdlab services/sim."""
