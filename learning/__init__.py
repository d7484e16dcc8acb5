"""pbdlab learning."""
