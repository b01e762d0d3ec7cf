"""jaxplore: embodied agents that explore procedural apartments, map them and describe them."""
__version__ = "0.1.0"
