"""CLI commands, one module each, every one exposing ``register(app)``."""
