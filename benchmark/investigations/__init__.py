"""One-off investigations: what trained attackers do, how far a scenario admits an attack (benchmark/README.md)."""
