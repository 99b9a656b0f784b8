"""Command-line entry point of the SubdivNet mesh-understanding service."""
