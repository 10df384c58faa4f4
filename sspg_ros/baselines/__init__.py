"""Reference baselines run through the same evaluation scheme (optional dependencies)."""
