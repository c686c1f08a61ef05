"""Pixel SAC: networks, augmentation, update."""
