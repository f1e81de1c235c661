"""One module per ``longcomp`` verb; each defines ``register(subparsers)``."""
