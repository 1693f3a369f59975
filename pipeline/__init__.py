"""Reading engine: validated, rectified gauge values from five-keypoint skeletons.

No UI and no training code here; onnxruntime is imported only by
:mod:`pipeline.detector`, and only when a model is loaded.
"""

from .errors import AnnotationFileError as AnnotationFileError
from .errors import GaugeError as GaugeError
from .errors import GeometryError as GeometryError
from .errors import ImageFileError as ImageFileError
from .errors import ModelFileError as ModelFileError
from .errors import SpecError as SpecError
from .reader import ValidityParams as ValidityParams
from .reader import read_skeleton as read_skeleton
from .schema import KEYPOINT_NAMES as KEYPOINT_NAMES
from .schema import DialLayout as DialLayout
from .schema import Direction as Direction
from .schema import GaugeSpec as GaugeSpec
from .schema import Keypoint as Keypoint
from .schema import Method as Method
from .schema import Reading as Reading
from .schema import Reason as Reason
from .schema import Skeleton as Skeleton
from .schema import Tick as Tick
from .schema import Visibility as Visibility
