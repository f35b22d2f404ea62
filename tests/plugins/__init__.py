"""Example method components, each one file with one decorated class (as a user would add)."""
