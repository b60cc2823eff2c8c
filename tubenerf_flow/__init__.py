"""tubenerf-flow: Tube-NeRF as a pipeline of cached, content-hashed stages."""

__version__ = "0.1.0"
