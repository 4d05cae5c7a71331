"""Demonstrations: the curve operators I and I^-1 (``curves``), one demo and its recording (``demo``),
the HDF5 dataset (``dataset``), the workspace regions (``region``), the expert demonstrator (``expert``)
and the jobs that make or grow datasets with it (``generate``)."""
