"""The gauge reader's second floor, above the reading engine (:mod:`pipeline`): the
workspace database (:mod:`datasets.store`), batch reading, review and history,
labelled-set export and import, augmentation, synthetic gauges and scenes, and
the training recipes (the ``train`` extra).

This package shares its import name with the Hugging Face ``datasets``
distribution.  The gauge reader installs into its own virtual environment; code
that needs this package calls :func:`pipeline.compat.require_our_datasets`, which
raises a clear error when the other one is imported instead.
"""

GAUGE_READER_DATASETS = True
"""Marker checked by :func:`pipeline.compat.require_our_datasets`."""
