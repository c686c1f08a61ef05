"""latentnn: sparse-reward manipulation from pixels with a few demonstrations."""

__version__ = "0.1.0"
