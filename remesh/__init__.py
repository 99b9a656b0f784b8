"""remesh package."""
