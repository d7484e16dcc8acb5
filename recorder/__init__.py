"""pbdlab recorder."""
