"""Experiments beyond the paper (benchmark/README.md)."""
