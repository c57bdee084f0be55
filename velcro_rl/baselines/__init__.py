"""velcro-rl."""
