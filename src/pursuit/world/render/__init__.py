"""world/render layer."""
