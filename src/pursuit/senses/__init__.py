"""senses layer."""
