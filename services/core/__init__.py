"""Pure cores: the paper's math as plain functions over numpy arrays. Never imports zenoh."""
