"""Evaluation: SPEC's protocol (250 test scenarios, SR / AS / SV / ANTO with intervals).

* :class:`EvalConfig`, :func:`eval_config`, :func:`draw_scenarios`: settings and the scenario draw.
* :func:`evaluate` -> :class:`EvalResult`: play the protocol batched and measure.
* :data:`POLICIES`, :func:`make_policy`, :class:`Policy`: what can be evaluated.
* :mod:`piloc.eval.metrics`: the metric definitions, pure functions.
"""

from piloc.eval.config import EvalConfig, draw_scenarios, eval_config
from piloc.eval.metrics import METRICS, EpisodeRecords, Estimate, compute_metrics
from piloc.eval.policies import (
    POLICIES,
    CheckpointPolicy,
    FrontierBaseline,
    Policy,
    RandomPolicy,
    make_policy,
)
from piloc.eval.runner import EvalResult, evaluate

__all__ = [
    "EvalConfig", "eval_config", "draw_scenarios", "METRICS", "EpisodeRecords", "Estimate", "compute_metrics",
    "POLICIES", "Policy", "RandomPolicy", "FrontierBaseline", "CheckpointPolicy", "make_policy",
    "EvalResult", "evaluate",
]
