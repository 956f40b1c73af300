"""revertive.introspection: is the running skill still nominal, and which skill is it?

Detectors fitted on nominal executions of one skill (`F1Threshold`, `F2Threshold`,
`GradientThreshold` on L-curves; the model-free `EnvelopeDetector` on raw samples; one `Detector`
interface, kinds registered in `DETECTORS`), calibrated by
cross-validation (leave-one-out by default); `SkillLibrary` (one model + detector per skill),
`OnlineMonitor` (one `Verdict` per sample), `AlarmTracker` (alarm onsets and offsets from
verdicts), `SkillIdentifier`; `metrics`, `figures`, `synthetic`.
"""

from revertive.introspection.alarms import AlarmEvent, AlarmKind, AlarmTracker
from revertive.introspection.calibration import (
    Fold,
    calibrate_curve_detector,
    calibrate_envelope,
    cross_validation_folds,
)
from revertive.introspection.detector import Detector
from revertive.introspection.envelope import EnvelopeDetector
from revertive.introspection.frames import FRAMES, PathFrame
from revertive.introspection.identify import IdentificationReport, SkillIdentifier
from revertive.introspection.library import (
    DETECTORS,
    SkillLibrary,
    UnknownSkillError,
    make_detector,
)
from revertive.introspection.monitor import OnlineMonitor
from revertive.introspection.thresholds import (
    F1Threshold,
    F2Threshold,
    GradientThreshold,
    threshold_for_false_alarm,
)
from revertive.verdict import Monitor, Verdict

__all__ = [
    "AlarmEvent",
    "AlarmKind",
    "AlarmTracker",
    "DETECTORS",
    "Detector",
    "EnvelopeDetector",
    "FRAMES",
    "F1Threshold",
    "F2Threshold",
    "Fold",
    "GradientThreshold",
    "IdentificationReport",
    "Monitor",
    "OnlineMonitor",
    "PathFrame",
    "SkillIdentifier",
    "SkillLibrary",
    "UnknownSkillError",
    "Verdict",
    "calibrate_curve_detector",
    "calibrate_envelope",
    "cross_validation_folds",
    "make_detector",
    "threshold_for_false_alarm",
]
