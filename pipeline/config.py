"""Where the bundled assets are, and the defaults every reader shares.

The assets (``static/``: the models, the demo workspace's photos, the samples) ship
inside the package as ``pipeline/static`` (in a source tree a link to the
repository's ``static/``), found through :mod:`importlib.resources`, so an
installed wheel reads and serves the demo as a source checkout does.

The defaults here are the single source for the command line, batch reading and
the app: change one here, not at its users.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

STATIC_DIR = Path(str(resources.files("pipeline") / "static"))
MODELS_DIR = STATIC_DIR / "models"
DEFAULT_MODEL = MODELS_DIR / "gauge-pose.onnx"
"""The bundled stage-1 detector (YOLO-pose, ONNX)."""
DEFAULT_CROP_MODEL = MODELS_DIR / "gauge-crop.onnx"
"""The bundled second-stage crop keypoint model (ONNX)."""
DEFAULT_NEEDLE_MODEL = MODELS_DIR / "gauge-needle.onnx"
"""The bundled needle strip model (ONNX), the crop model's third stage."""
DEFAULT_TRUST_MODEL = MODELS_DIR / "gauge-trust.json"
"""The bundled reliability gate's weights (:mod:`pipeline.trust`)."""
DEMO_DIR = STATIC_DIR / "demo"
SAMPLES_DIR = STATIC_DIR / "samples"

DETECTION_CONF = 0.25
"""Detections below this score are dropped (``gauge read --conf``)."""
NMS_IOU = 0.7
"""Non-maximum suppression's overlap threshold."""
ARUCO_DICTIONARY = "DICT_ARUCO_ORIGINAL"
"""The ArUco dictionary of inspection points' markers (``gauge read --aruco-dict``)."""
MARKER_SIDE_MM = 30.0
"""The printed marker's side (``gauge read --marker-mm``)."""
