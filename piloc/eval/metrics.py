"""The paper's evaluation metrics with confidence intervals (SPEC "Evaluation protocol").

Pure functions of per-episode records (numpy arrays, one entry per episode):

* **SR**, success rate: fraction of successful episodes; interval: Wilson
  score interval (good coverage near 0 and 1, where the normal one fails).
* **AS**, average steps: mean steps over *all* episodes, a failure counting
  as ``max_steps``; interval: normal approximation ``mean +- z * s / sqrt(n)``
  with the sample standard deviation ``s`` (``ddof=1``), clipped to the
  possible range ``[0, max_steps]``.
* **SV**, step variance: *population* variance (``ddof=0``) of the steps of
  the successful episodes; interval: percentile bootstrap (resample the
  successful episodes with replacement, take the population variance of each
  resample, report the ``(1 -+ confidence) / 2`` quantiles), with a seeded
  ``numpy.random.default_rng(seed)`` so it is reproducible.
* **ANTO**, average number of targets obtained: mean targets found per
  episode, failures included; normal interval as AS, clipped to
  ``[0, n_targets]``.
* **messages**, **bytes**: mean map messages and bytes exchanged per
  episode; normal interval as AS, clipped at 0.

Undefined values (SV without a successful episode, a mean's interval from a
single episode) are ``nan``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from statistics import NormalDist

import numpy as np

#: Metric names in table order.
METRICS = ("SR", "AS", "SV", "ANTO", "messages", "bytes")


@dataclass(frozen=True)
class Estimate:
    """A metric value with its confidence interval ``[low, high]`` and how that was computed."""

    value: float
    low: float
    high: float
    #: "wilson", "normal" or "bootstrap-percentile".
    method: str

    def to_dict(self) -> dict:
        """Plain values; ``nan`` becomes ``None`` so the JSON stays standard."""
        return {key: (None if isinstance(v, float) and math.isnan(v) else v) for key, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, values: dict) -> "Estimate":
        def number(v):
            return math.nan if v is None else float(v)

        return cls(number(values["value"]), number(values["low"]), number(values["high"]), values["method"])


@dataclass
class EpisodeRecords:
    """What the metrics need from ``D`` episodes; every field an array of length ``D``.

    Attributes:
        success: bool, every target found.
        steps: int, steps the episode lasted (``max_steps`` for a failure).
        targets_found: int.
        messages, bytes: float, map messages and bytes exchanged in the episode.
    """

    success: np.ndarray
    steps: np.ndarray
    targets_found: np.ndarray
    messages: np.ndarray
    bytes: np.ndarray

    def __post_init__(self):
        self.success = np.asarray(self.success, dtype=bool)
        self.steps = np.asarray(self.steps, dtype=np.int64)
        self.targets_found = np.asarray(self.targets_found, dtype=np.int64)
        self.messages = np.asarray(self.messages, dtype=np.float64)
        self.bytes = np.asarray(self.bytes, dtype=np.float64)
        lengths = {len(getattr(self, name)) for name in ("success", "steps", "targets_found", "messages", "bytes")}
        if len(lengths) != 1:
            raise ValueError(f"episode records need one entry per episode in every field, got lengths {sorted(lengths)}")

    def __len__(self) -> int:
        return len(self.success)


def z_value(confidence: float) -> float:
    """The two-sided standard normal quantile for ``confidence`` (1.959964 for 0.95)."""
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence={confidence!r} must lie strictly between 0 and 1")
    return NormalDist().inv_cdf(0.5 + confidence / 2.0)


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a proportion ``successes / n``; ``(nan, nan)`` when ``n == 0``."""
    if n == 0:
        return math.nan, math.nan
    z = z_value(confidence)
    p = successes / n
    denominator = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z / denominator * math.sqrt(p * (1.0 - p) / n + z * z / (4.0 * n * n))
    # At 0 and n successes the bound is exactly 0 (or 1); rounding would leave 1e-17.
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high


def success_rate(success, confidence: float = 0.95) -> Estimate:
    """SR: fraction of successful episodes, Wilson interval."""
    success = np.asarray(success, dtype=bool)
    n = len(success)
    value = float(success.mean()) if n else math.nan
    low, high = wilson_interval(int(success.sum()), n, confidence)
    return Estimate(value, low, high, "wilson")


def mean_estimate(values, confidence: float = 0.95, lowest: float = -math.inf,
                  highest: float = math.inf) -> Estimate:
    """Mean with the normal interval ``mean +- z * s / sqrt(n)`` (``s`` with ddof=1), clipped to ``[lowest, highest]``."""
    values = np.asarray(values, dtype=np.float64)
    n = len(values)
    if n == 0:
        return Estimate(math.nan, math.nan, math.nan, "normal")
    mean = float(values.mean())
    if n < 2:
        return Estimate(mean, math.nan, math.nan, "normal")
    half = z_value(confidence) * float(values.std(ddof=1)) / math.sqrt(n)
    return Estimate(mean, max(lowest, mean - half), min(highest, mean + half), "normal")


def average_steps(steps, success, max_steps: int, confidence: float = 0.95) -> Estimate:
    """AS: mean steps over all episodes, a failure counting as ``max_steps``."""
    steps = np.where(np.asarray(success, dtype=bool), np.asarray(steps, dtype=np.int64), int(max_steps))
    return mean_estimate(steps, confidence, 0.0, float(max_steps))


def population_variance(values) -> float:
    values = np.asarray(values, dtype=np.float64)
    return float(values.var(ddof=0)) if len(values) else math.nan


def step_variance(steps, success, confidence: float = 0.95, samples: int = 2000, seed: int = 0) -> Estimate:
    """SV: population variance of the steps of successful episodes, percentile-bootstrap interval."""
    successful = np.asarray(steps, dtype=np.float64)[np.asarray(success, dtype=bool)]
    n = len(successful)
    value = population_variance(successful)
    if n < 2:
        return Estimate(value, math.nan, math.nan, "bootstrap-percentile")
    generator = np.random.default_rng(seed)
    draws = successful[generator.integers(0, n, size=(samples, n))]
    variances = draws.var(axis=1, ddof=0)
    tail = (1.0 - confidence) / 2.0
    low, high = np.quantile(variances, [tail, 1.0 - tail])
    return Estimate(value, float(low), float(high), "bootstrap-percentile")


def compute_metrics(records: EpisodeRecords, max_steps: int, confidence: float = 0.95,
                    bootstrap_samples: int = 2000, bootstrap_seed: int = 0,
                    n_targets: int | None = None) -> dict[str, Estimate]:
    """Every metric of :data:`METRICS` for ``records`` (module doc for the definitions).

    ``n_targets`` bounds ANTO's interval from above (default: no bound).
    """
    most = math.inf if n_targets is None else float(n_targets)
    return {
        "SR": success_rate(records.success, confidence),
        "AS": average_steps(records.steps, records.success, max_steps, confidence),
        "SV": step_variance(records.steps, records.success, confidence, bootstrap_samples, bootstrap_seed),
        "ANTO": mean_estimate(records.targets_found, confidence, 0.0, most),
        "messages": mean_estimate(records.messages, confidence, 0.0),
        "bytes": mean_estimate(records.bytes, confidence, 0.0),
    }


def format_estimate(name: str, estimate: Estimate, interval: bool = True) -> str:
    """``95.6% [93.1, 97.3]`` for SR, ``129.08 [121.3, 136.9]`` for the others."""
    if name == "SR":
        text = _number(100 * estimate.value, 1) + "%"
        bounds = (_number(100 * estimate.low, 1), _number(100 * estimate.high, 1))
    else:
        digits = {"AS": 2, "SV": 1, "ANTO": 3, "messages": 1, "bytes": 0}.get(name, 2)
        text = _number(estimate.value, digits)
        bounds = (_number(estimate.low, digits), _number(estimate.high, digits))
    if interval and not any(b == "nan" for b in bounds):
        text += f" [{bounds[0]}, {bounds[1]}]"
    return text


def _number(value: float, digits: int) -> str:
    return "nan" if value is None or math.isnan(value) else f"{value:.{digits}f}"
