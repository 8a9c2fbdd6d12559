"""The paper's baselines: an ensemble of BC actors (doubt), and BC on equal expert data."""
