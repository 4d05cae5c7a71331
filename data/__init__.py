"""Demonstrations: curve operators I and I^-1, the HDF5 dataset, the expert demonstrator and coverage."""
