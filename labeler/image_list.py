"""The labeler's image list: which images a filter shows, and how each is named (its
original file name, never the content hash).  Pure functions over workspace rows."""

from __future__ import annotations

from pathlib import Path

FILTERS = ("all", "unlabelled", "labelled", "unverified")
"""Fixed filters; a gauge type's option ("type: NAME") shows the images with a gauge of it."""


def filter_options(type_names: dict[int, str]) -> tuple[str, ...]:
    return (*FILTERS, *(f"type {tid}: {name}" for tid, name in type_names.items()))


def shown(images: list, instances: list, which: str) -> list[int]:
    """Indices into ``images`` (workspace ImageRows, in the app's order) that the filter
    ``which`` (from :func:`filter_options`) shows.  ``instances``: every InstanceRow."""
    by_image: dict[int, list] = {}
    for inst in instances:
        by_image.setdefault(inst.image_id, []).append(inst)
    if which not in FILTERS and not which.startswith("type "):
        raise ValueError(f"unknown image filter {which!r}")
    tid = int(which[5:].split(":")[0]) if which.startswith("type ") else None

    def keep(gauges: list) -> bool:
        if tid is not None:
            return any(g.gauge_type_id == tid for g in gauges)
        return {
            "all": True,
            "unlabelled": not gauges,
            "labelled": bool(gauges),
            "unverified": any(not g.verified for g in gauges),
        }[which]

    return [i for i, im in enumerate(images) if keep(by_image.get(im.id, []))]


def label(index: int, image) -> str:
    """``"3: boiler-2.jpg"``: the position in the workspace (unique) and the original name."""
    return f"{index + 1}: {Path(image.original_path).name}"
