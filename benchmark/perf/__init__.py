"""Performance tools: training speed, profiles, the update rate, torch.compile (benchmark/README.md)."""
