"""Pixel SAC: networks and update (the crops live in latentnn.augment)."""
