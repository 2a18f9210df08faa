"""Paired comparison of two methods on the scenarios both played: SR and AS differences, and a test.

Two methods evaluated on the same scenarios (the same eval seeds) can be
compared far more sharply than by setting their two SR intervals side by
side: most scenarios are solved by both or by neither, and only the
scenarios where they disagree say which is better. This module pairs the
episodes of a method with those of a reference by scenario and reports:

* **SR difference**, method minus reference: the mean over scenarios of
  ``d_s = m_s - r_s``, where ``m_s`` is the method's share of successful
  episodes on scenario ``s`` (a method with three training seeds has three
  episodes there, so ``m_s`` is 0, 1/3, 2/3 or 1) and ``r_s`` the
  reference's. Its interval is the normal one of a mean of the ``d_s``
  (``mean +- z * sd / sqrt(n)``, ``ddof=1``); the scenario is the unit, so
  a method's training seeds are not counted as independent scenarios.
* **won / lost**: pairs of one episode of the method and one of the
  reference on the same scenario where only the method's / only the
  reference's succeeded (with one episode each, the scenarios where they
  disagree), scaled to one pair a scenario, so the SR difference is
  ``(won - lost) / scenarios``.
* **p**, two-sided, of "no difference": with one episode of each per
  scenario, McNemar's exact test (the sign test on won against lost);
  otherwise (several training seeds, say) the normal test of the mean of the
  ``d_s``, the same statistic as the interval, or, when every ``d_s`` that
  is not 0 has the same size (no spread to estimate), the sign test on how
  many are above and below 0. A small p says the methods differ; a large
  one says these scenarios cannot tell them apart. With only a handful of
  scenarios where the two disagree, read p rather than the interval: the
  interval is the normal approximation, too narrow for a few disagreements
  (5 won and 0 lost in 1,000 give an interval above 0 beside McNemar's
  p = 0.0625).
* **AS difference**: the same paired mean of the steps (a failure counts as
  ``max_steps``, as AS counts it).

A scenario is identified by the evaluation settings that draw and play it
(split, agents, targets, step limit), its map (index and name, so folders
evaluated on other map pools do not pair) and its environment seed, so only
episodes of the very same scenario are paired.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

from piloc.eval.metrics import Estimate, mean_estimate

#: The evaluation settings that, with the map and the env seed, make a scenario.
SCENARIO_SETTINGS = ("split", "n_agents", "n_targets", "max_steps")


@dataclass(frozen=True)
class PairedDifference:
    """Method minus reference over the scenarios both played (module doc).

    Attributes:
        scenarios: how many scenarios were paired.
        sr: SR difference as a fraction (-1 to 1), with its interval.
        steps: AS difference in steps, with its interval.
        won: episode pairs where only the method's episode succeeded.
        lost: episode pairs where only the reference's succeeded.
        p_value: two-sided p of "no SR difference".
        test: "mcnemar-exact" (one episode of each per scenario) or "normal".
    """

    scenarios: int
    sr: Estimate
    steps: Estimate
    won: float
    lost: float
    p_value: float
    test: str

    def to_dict(self) -> dict:
        return {"scenarios": self.scenarios, "SR": self.sr.to_dict(), "AS": self.steps.to_dict(),
                "won": self.won, "lost": self.lost, "p_value": self.p_value, "test": self.test}

    def cells(self) -> list[str]:
        """Table cells: scenarios, SR difference in points, won / lost, p (and its test), AS difference."""
        return [f"{self.scenarios:,}", _signed(100 * self.sr.value, 100 * self.sr.low, 100 * self.sr.high, 2) + " pt",
                self._pairs(), f"{_p_text(self.p_value)} ({TEST_NAMES[self.test]})",
                _signed(self.steps.value, self.steps.low, self.steps.high, 2)]

    def _pairs(self) -> str:
        # Whole pairs when each scenario has one episode a side, else tenths (a third of a pair is common).
        if self.test == "mcnemar-exact":
            return f"{self.won:.0f} / {self.lost:.0f}"
        return f"{self.won:.1f} / {self.lost:.1f}"


#: Headers matching :meth:`PairedDifference.cells`.
HEADERS = ("scenarios paired", "SR difference", "episode pairs won / lost", "p", "AS difference")
#: The cells of a row that shares no scenario with the reference (:class:`NoSharedScenarios`).
UNPAIRED_CELLS = ("0 (other scenarios)",) + ("—",) * (len(HEADERS) - 1)


class NoSharedScenarios(ValueError):
    """The method and the reference played no scenario in common (other eval seeds or settings)."""


TEST_NAMES = {"mcnemar-exact": "McNemar", "normal": "normal"}


def sign_test(better: int, worse: int) -> float:
    """Exact two-sided sign test: the chance of a split at least this uneven if both directions were equally likely."""
    if better < 0 or worse < 0:
        raise ValueError(f"sign_test counts must be at least 0, got better={better}, worse={worse}")
    n = better + worse
    if n == 0:
        return 1.0
    smaller = min(better, worse)
    # log-space sum of binomial(n, 1/2) probabilities up to the smaller count: exact and safe for large n.
    logs = [math.lgamma(n + 1) - math.lgamma(k + 1) - math.lgamma(n - k + 1) - n * math.log(2.0)
            for k in range(smaller + 1)]
    top = max(logs)
    tail = math.exp(top) * sum(math.exp(value - top) for value in logs)
    return min(1.0, 2.0 * tail)


def scenario_keys(result) -> list[tuple]:
    """The scenario of every episode of an :class:`~piloc.eval.runner.EvalResult` (module doc)."""
    settings = tuple(result.eval[name] for name in SCENARIO_SETTINGS)
    episodes = result.episodes
    names = episodes.get("map_name") or [None] * len(episodes["map_id"])
    return [settings + (int(m), name, int(s)) for m, name, s in zip(episodes["map_id"], names, episodes["env_seed"])]


def per_scenario(results: Sequence) -> dict[tuple, tuple[float, float, int]]:
    """Scenario -> (share of successful episodes, mean steps with failures at ``max_steps``, episodes) over ``results``."""
    successes: dict[tuple, list[float]] = {}
    steps: dict[tuple, list[float]] = {}
    for result in results:
        limit = int(result.eval["max_steps"])
        for key, won, lasted in zip(scenario_keys(result), result.episodes["success"], result.episodes["steps"]):
            successes.setdefault(key, []).append(float(bool(won)))
            steps.setdefault(key, []).append(float(lasted) if won else float(limit))
    return {key: (float(np.mean(successes[key])), float(np.mean(steps[key])), len(successes[key]))
            for key in successes}


def paired_difference(method: Sequence, reference: Sequence, confidence: float = 0.95) -> PairedDifference:
    """``method`` minus ``reference``, each a list of EvalResults (training seeds, eval seeds), paired by scenario.

    Raises:
        NoSharedScenarios: when the two share no scenario (other eval seeds or settings).
    """
    ours, theirs = per_scenario(method), per_scenario(reference)
    shared = [key for key in ours if key in theirs]
    if not shared:
        raise NoSharedScenarios(f"no scenario in common: the method played {len(ours)} scenarios and the reference "
                                f"{len(theirs)}, none with the same split, agents, targets, step limit, map and env "
                                "seed; evaluate both with the same eval seeds and settings")
    success_gap = np.array([ours[key][0] - theirs[key][0] for key in shared])
    step_gap = np.array([ours[key][1] - theirs[key][1] for key in shared])
    # Won / lost as episode pairs, over each scenario's (method episode, reference episode) pairs,
    # scaled to one pair a scenario so that (won - lost) / scenarios is the SR difference.
    won = float(sum(ours[key][0] * (1.0 - theirs[key][0]) for key in shared))
    lost = float(sum((1.0 - ours[key][0]) * theirs[key][0] for key in shared))
    sr = mean_estimate(success_gap, confidence, -1.0, 1.0)
    if all(ours[key][2] == 1 and theirs[key][2] == 1 for key in shared):
        return PairedDifference(len(shared), sr, mean_estimate(step_gap, confidence), won, lost,
                                sign_test(int(won), int(lost)), "mcnemar-exact")
    return PairedDifference(len(shared), sr, mean_estimate(step_gap, confidence), won, lost,
                            normal_test(success_gap), "normal")


#: Differences closer to 0 than this count as 0 (1/3 - 1/3 leaves about 1e-17).
TOLERANCE = 1e-9


def normal_test(differences: np.ndarray) -> float:
    """Two-sided p of a zero mean for ``differences``, by the normal approximation.

    When the non-zero differences all have one size, there is no spread to
    estimate the mean's error from (a normal test would report certainty), so
    the sign test on how many lie above and below 0 decides instead.
    """
    differences = np.asarray(differences, dtype=np.float64)
    nonzero = differences[np.abs(differences) > TOLERANCE]
    if len(nonzero) == 0:
        return 1.0
    if np.ptp(np.abs(nonzero)) <= TOLERANCE:
        return sign_test(int((nonzero > 0).sum()), int((nonzero < 0).sum()))
    n = len(differences)
    z = abs(float(differences.mean())) / (float(differences.std(ddof=1)) / math.sqrt(n))
    return 2.0 * (1.0 - NormalDist().cdf(z))


def _signed(value: float, low: float, high: float, digits: int) -> str:
    if math.isnan(low) or math.isnan(high):
        return f"{value:+.{digits}f}"
    return f"{value:+.{digits}f} [{low:+.{digits}f}, {high:+.{digits}f}]"


def _p_text(p: float) -> str:
    return "< 0.001" if p < 0.001 else f"{p:.3f}"
