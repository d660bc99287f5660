"""The runners that regenerate the paper's tables and figures (benchmark/README.md)."""
