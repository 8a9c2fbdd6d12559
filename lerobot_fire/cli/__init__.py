"""Console entry points: configuration and wiring only."""
