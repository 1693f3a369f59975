"""Dataset code of the gauge reader: synthetic gauges (and, later, the store,
augmentation and export).

This package shares its import name with the Hugging Face ``datasets``
distribution.  The gauge reader installs into its own virtual environment; code
that needs this package calls :func:`pipeline.compat.require_our_datasets`, which
raises a clear error when the other one is imported instead.
"""

GAUGE_READER_DATASETS = True
"""Marker checked by :func:`pipeline.compat.require_our_datasets`."""
