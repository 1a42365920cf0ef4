"""The recorder: the graph into self-contained, crash-safe MCAP files; `locoman record`, `locoman recover`."""
