"""Joint detection: ONNX-run joint regressors driven by spec files, person tracking in video.

The default regressor is BlazePose GHUM (``configs/detectors/blazepose_full.yaml``);
any ONNX export can be described by a spec file. See ``torchcap detect --help``
and :mod:`torchcap.detect.result` for the output file; :mod:`torchcap.detect.subject`
for choosing the person to follow, :mod:`torchcap.detect.identity` for keeping them.
"""

from torchcap.detect.identity import Identity, IdentityOptions
from torchcap.detect.mapping import JointMapping, load_mapping
from torchcap.detect.people import find_people
from torchcap.detect.person import Detection, PersonDetector, select_person
from torchcap.detect.pipeline import JointDetector
from torchcap.detect.regressor import CropLandmarks, JointRegressor, decode_outputs, preprocess
from torchcap.detect.result import DetectionResult
from torchcap.detect.roi import Roi, crop, crop_to_image, roi_from_box, roi_from_points
from torchcap.detect.spec import DetectorSpec, default_spec_path, load_spec
from torchcap.detect.subject import SubjectChoice, SubjectOptions, SubjectSpec, parse_subject
from torchcap.detect.tracker import FramePose, PoseTracker

__all__ = [
    "CropLandmarks",
    "Detection",
    "DetectionResult",
    "DetectorSpec",
    "FramePose",
    "Identity",
    "IdentityOptions",
    "JointDetector",
    "JointMapping",
    "JointRegressor",
    "PersonDetector",
    "PoseTracker",
    "Roi",
    "SubjectChoice",
    "SubjectOptions",
    "SubjectSpec",
    "crop",
    "crop_to_image",
    "decode_outputs",
    "default_spec_path",
    "find_people",
    "load_mapping",
    "load_spec",
    "parse_subject",
    "preprocess",
    "roi_from_box",
    "roi_from_points",
    "select_person",
]
