"""pbdlab services/sensors."""
