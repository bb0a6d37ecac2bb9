"""User-side examples (not part of the installed package): import them from the repository root."""
