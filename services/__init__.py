"""locoman: manipulability-aware shared locomanipulation over Zenoh."""
__version__ = "0.1.0"
