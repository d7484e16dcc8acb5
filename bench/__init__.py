"""pbdlab bench."""
