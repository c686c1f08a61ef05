"""Scripted demonstrations: policies, collection and robomimic-style HDF5 files."""
