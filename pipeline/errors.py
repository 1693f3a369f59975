"""Exceptions of the reading engine, split by what the caller can do about them.

::

    GaugeError
    ├── ModelFileError        the ONNX file is missing, not ONNX, or not a 5-keypoint pose export
    ├── ImageFileError        an image cannot be read (missing, truncated, not an image, too large)
    ├── AnnotationFileError   a keypoint / label / spec file is malformed (names file and line)
    ├── SpecError             a gauge spec is invalid (names the field)
    └── GeometryError         degenerate geometry inside the math (collinear points, w = 0)

Readings never raise for bad geometry: :func:`pipeline.reader.read_skeleton` turns a
``GeometryError`` into an ``unavailable`` reading with a reason.  The exceptions are
for code that calls the math directly and for files that cannot be read at all.
"""

from __future__ import annotations


class GaugeError(Exception):
    """Base of every error this package raises on purpose."""


class ModelFileError(GaugeError):
    """A model or gate file cannot be used (missing, not ONNX, wrong keypoint shape, no
    metadata; a reliability gate of other features or with bad numbers)."""


def require_kind(meta: dict[str, str], path, kind: str, what: str) -> None:
    """ModelFileError unless the ONNX metadata ``meta`` of ``path`` says
    ``gauge_reader_kind: kind`` (``what``: the model's name, for the message)."""
    if meta.get("gauge_reader_kind") != kind:
        raise ModelFileError(
            f"{path}: not a {what} (metadata gauge_reader_kind "
            f"{meta.get('gauge_reader_kind')!r}, expected {kind!r})"
        )


class ImageFileError(GaugeError):
    """An image file cannot be decoded into a usable picture."""


class AnnotationFileError(GaugeError):
    """A keypoint, label or spec file is malformed; the message names the file and line."""


class SpecError(GaugeError):
    """A gauge specification is inconsistent; the message names the field."""


class GeometryError(GaugeError):
    """The points given cannot define the requested transform (collinear, coincident, at infinity)."""
