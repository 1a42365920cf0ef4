"""The thin shell every service shares: Zenoh session, liveliness, diag, params, e-stop, signals."""
