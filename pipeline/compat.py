"""Guards against a foreign package shadowing ours under the same import name."""

from __future__ import annotations

import importlib

from .errors import GaugeError


def require_our_datasets():
    """Import and return our ``datasets`` package, or raise GaugeError when the
    name resolves to another distribution (e.g. Hugging Face ``datasets``)."""
    mod = importlib.import_module("datasets")
    if not getattr(mod, "GAUGE_READER_DATASETS", False):
        where = getattr(mod, "__file__", "?")
        raise GaugeError(
            f"'import datasets' found another package at {where}, not the gauge reader's. "
            "Install gauge-reader into its own virtual environment (see README)."
        )
    return mod
