"""Named, validated settings of `SkillLibrary` and its monitors: one source for the library, the
campaigns and the command line.

A `Preset` holds every parameter of a library (model, detector, their parameters per kind,
calibration) and of its monitors (debounce, warmup). `revertive presets` prints them;
docs/presets.md says what each is for, what it was validated on and why each value is what it is.

- "campaign": the simulated campaigns' settings (`revertive.experiments.pipeline` reads them from
  here); positions in the goal frame, so it needs recordings that carry goals (the executor's).
- "real-robot": the campaign's model, detector and monitor on recordings without goals (robot
  bags, CSV files): positions as recorded, calibration on 5 interleaved folds, quaternion signs
  kept continuous and the wrench tared on each execution's first 10 samples, in training and
  monitoring (`revertive.hygiene`). The command line's default.
- "paper": the method as the paper states it: sHDP-HMM with its own defaults, F2, leave-one-out,
  no debounce.

The monitoring of revert motions validated in the simulated campaigns (`revert_monitor_params`)
is not part of a preset: it applies to libraries with models of revert motions, and its warmup is
a duration, converted to samples at the training recordings' rate.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from revertive._validation import check_scalar
from revertive.events import REVERT_PREFIX
from revertive.exceptions import ValidationError
from revertive.robot import per_channel

__all__ = ["DEFAULT_PRESET", "PRESETS", "Preset", "REVERT_ALLOWANCE", "REVERT_POSITION_FLOOR",
           "REVERT_WARMUP_FACTOR", "REVERT_WARMUP_S",
           "SENSOR_NOISE_FLOOR", "get_preset", "revert_monitor_params", "revert_noise_floor",
           "revert_warmup_samples"]

#: Noise floor (raw units, `noise_floor` of both models) on the orientation only: 0.005 per
#: quaternion component. Its measurements are in docs/presets.md.
SENSOR_NOISE_FLOOR = per_channel(position=0.0, orientation=5e-3, force=0.0, torque=0.0)

#: Monitor warmup (s) of the revert motions validated with monitored reverts in the simulated
#: campaigns (140 samples at the simulator's 200 Hz; docs/introspection.md, "Revert motions").
REVERT_WARMUP_S = 0.7
#: During that warmup, crossings of this many times the threshold still flag (`OnlineMonitor`'s
#: `warmup_factor`).
REVERT_WARMUP_FACTOR = 10.0
#: Start-wrench allowance (samples; 50 ms at 200 Hz) of the revert motions' models validated with
#: the two above (`SkillLibrary.skill_wrench_allowance`, `revertive.hygiene`).
REVERT_ALLOWANCE = 10

#: Noise floor (m) of the revert motions' position channels (`SkillLibrary.skill_noise_floor`):
#: along their path, training reverts stray from it by a fraction of a millimetre.
REVERT_POSITION_FLOOR = 0.002

_CAMPAIGN_MODEL_PARAMS: dict[str, dict] = {
    "hmm": {"n_states": 5, "covariance_type": "diag", "n_iter": 20, "min_covar": 1e-2,
            "noise_floor": SENSOR_NOISE_FLOOR},
    "shdp": {"observation": "diagonal", "n_max_states": 6, "n_laps": 20, "min_covar": 0.1,
             "noise_floor": SENSOR_NOISE_FLOOR},
}
_CAMPAIGN_DETECTOR_PARAMS: dict[str, dict] = {
    "f2": {"window": 5}, "f1": {}, "gradient": {"window": 5}, "envelope": {},
}
#: Real arms repeat a skill at speeds 10-15 % apart and with few demonstrations: the envelope
#: tolerates rates, pools and shrinks its spread, and keeps the point-estimate threshold
#: (docs/presets.md, "envelope on a real arm").
_REAL_ROBOT_DETECTOR_PARAMS: dict[str, dict] = {
    **_CAMPAIGN_DETECTOR_PARAMS,
    "envelope": {"time_tolerance": 0.12, "spread_window": 5, "shrinkage": 2.0,
                 "calibration_confidence": None},
}


@dataclass(frozen=True)
class Preset:
    """Every setting of a library and its monitors, under a name.

    `model_params` and `detector_params` are per kind ({"shdp": {...}, "hmm": {...}}), so that
    choosing another model or detector keeps the preset's settings for it.
    """

    name: str
    purpose: str
    validated_on: str
    model: str = "shdp"
    detector: str = "f2"
    target_false_alarm: float = 0.01
    frame: str = "world"
    cv_folds: int | None = None
    threshold_confidence: float | None = None
    outlier_ratio: float | None = None
    tare_samples: int | None = None
    sign_continuity: bool = False
    model_params: Mapping[str, dict] = field(default_factory=dict)
    detector_params: Mapping[str, dict] = field(default_factory=dict)
    monitor_params: Mapping[str, Any] = field(default_factory=dict)

    def library_params(self, **overrides: Any) -> dict[str, Any]:
        """`SkillLibrary` keyword arguments of this preset, `overrides` applied (None values are
        ignored; "model_params" and "detector_params" are merged key by key into the preset's
        parameters of the chosen kind)."""
        given = {k: v for k, v in overrides.items() if v is not None}
        unknown = set(given) - set(_LIBRARY_KEYS) - {"model_params", "detector_params"}
        if unknown:
            raise ValidationError(f"unknown library parameters {sorted(unknown)}; expected some of "
                                  f"{sorted(_LIBRARY_KEYS + ('model_params', 'detector_params'))}")
        out = {k: getattr(self, k) for k in _LIBRARY_KEYS}
        out.update({k: v for k, v in given.items() if k in _LIBRARY_KEYS})
        out["model_params"] = {**copy.deepcopy(dict(self.model_params.get(out["model"], {}))),
                               **given.get("model_params", {})} or None
        out["detector_params"] = {
            **copy.deepcopy(dict(self.detector_params.get(out["detector"], {}))),
            **given.get("detector_params", {})} or None
        out["monitor_params"] = dict(self.monitor_params) or None
        out["preset"] = self.name
        return out

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name, "purpose": self.purpose, "validated_on": self.validated_on,
            **{k: getattr(self, k) for k in _LIBRARY_KEYS},
            "model_params": copy.deepcopy(dict(self.model_params)),
            "detector_params": copy.deepcopy(dict(self.detector_params)),
            "monitor_params": dict(self.monitor_params),
        }


_LIBRARY_KEYS = ("model", "detector", "target_false_alarm", "frame", "cv_folds",
                 "threshold_confidence", "outlier_ratio", "tare_samples", "sign_continuity")

PRESETS: dict[str, Preset] = {
    p.name: p
    for p in (
        Preset(
            name="campaign",
            purpose="the simulated campaigns (revertive reproduce); needs goals in the recordings",
            validated_on="seed-0, -1 and -2 campaigns of docs/results (simulated Panda, "
                         "pick-and-place and drawer)",
            frame="goal",
            model_params=_CAMPAIGN_MODEL_PARAMS,
            detector_params=_CAMPAIGN_DETECTOR_PARAMS,
            monitor_params={"debounce": 10, "warmup": 5},
        ),
        Preset(
            name="real-robot",
            purpose="recordings of a real arm without goal events (bags, CSV); the command "
                    "line's default",
            validated_on="the three Baxter pick-and-place bags by leave-one-out trial "
                         "(docs/presets.md) and a 15-trial session of the lab's; model, F2 and "
                         "monitor as in 'campaign', the envelope for real arms",
            frame="world",
            cv_folds=5,
            sign_continuity=True,
            tare_samples=10,
            model_params=_CAMPAIGN_MODEL_PARAMS,
            detector_params=_REAL_ROBOT_DETECTOR_PARAMS,
            monitor_params={"debounce": 10, "warmup": 5},
        ),
        Preset(
            name="paper",
            purpose="the method as the paper states it (sHDP-HMM defaults, F2, leave-one-out, "
                    "no debounce), for comparison",
            validated_on="nothing beyond the paper; slower and more alarm-prone than the others",
            frame="world",
            monitor_params={"debounce": 1, "warmup": 0},
        ),
    )
}
DEFAULT_PRESET = "real-robot"


def get_preset(name: str) -> Preset:
    """The preset called `name`; an unknown name is an error listing the presets."""
    if name not in PRESETS:
        raise ValidationError(f"unknown preset {name!r}; expected one of {sorted(PRESETS)}")
    return PRESETS[name]


def revert_warmup_samples(rate_hz: float, seconds: float = REVERT_WARMUP_S) -> int:
    """A revert warmup of `seconds` in samples at `rate_hz` (at least 1)."""
    check_scalar(rate_hz, "rate_hz", min_val=0.0, include_min=False)
    check_scalar(seconds, "seconds", min_val=0.0, include_min=False)
    return max(1, round(seconds * rate_hz))


def revert_monitor_params(warmup: int, factor: float | None = REVERT_WARMUP_FACTOR,
                          ) -> dict[str, Any]:
    """`SkillLibrary.monitor_params` entries of a revert warmup of `warmup` samples (0: none,
    so the revert motions take the nodes' warmup) with crossings of `factor` x the threshold
    flagging during it (None: none). The factor acts in the nodes' warmups too (`OnlineMonitor`),
    as it did where it was validated."""
    check_scalar(warmup, "revert warmup", kind=int, min_val=0)
    if factor is not None:
        check_scalar(factor, "revert warmup factor", min_val=1.0, include_min=False)
    if not warmup:
        if factor is not None:
            raise ValidationError("a revert warmup factor needs a revert warmup (> 0 samples)")
        return {}
    return {"skill_warmup": {REVERT_PREFIX: warmup},
            **({"warmup_factor": float(factor)} if factor is not None else {})}


def revert_noise_floor(position: float | None = REVERT_POSITION_FLOOR) -> dict[str, Any] | None:
    """`SkillLibrary.skill_noise_floor` of a noise floor of `position` metres on the revert
    motions' position channels (None or 0: none)."""
    if not position:
        return None
    check_scalar(position, "revert position floor", min_val=0.0, include_min=False)
    return {REVERT_PREFIX: per_channel(position=position, orientation=0.0, force=0.0, torque=0.0)}
