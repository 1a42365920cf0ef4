"""Message schemas, key expressions and config: the single source of truth for the wire contract."""
