"""The reward terms the engine computes itself, inside its step kernel ("fused" terms).

A reward term plugin either computes its value in torch
(``RewardTerm.__call__``) or declares a :class:`FusedTerm`: one of the
paper's terms with its parameters, which the step kernel evaluates for
every agent in the same task as the sensing (and the numpy reference,
:meth:`piloc.sim.reference.ReferenceSim.reward`, the same way). Built-in
and third-party terms declare it the same way; the engine never checks
which plugin a term came from.

Every fused term of a config contributes ``weight * term``, in the fixed
order of :data:`FUSED_KINDS`, each term evaluated as (per agent, float32):

* ``exploration (per_cell)``: ``per_cell * n_e``;
* ``reexploration (scale, offset, found_value)``: ``found_value`` if the
  agent found a target this step, else ``scale * reexplore_sum + offset``;
* ``collision (penalty)``: ``-penalty * collided``;
* ``pheromone (alpha, beta)``: ``alpha * (I' - I) / I' + beta * (I' - I)``,
  the first part 0 when ``I' = 0``;
* ``target_found (bonus)``: ``bonus * found_by_agent``.

The kernel reads them as one float32 vector (:func:`pack`): per kind a
block ``[present, weight, params...]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Fused kinds, in the order their weighted values are summed, with their parameters.
FUSED_KINDS = {
    "exploration": ("per_cell",),
    "reexploration": ("scale", "offset", "found_value"),
    "collision": ("penalty",),
    "pheromone": ("alpha", "beta"),
    "target_found": ("bonus",),
}


def _offsets() -> dict[str, int]:
    offsets, at = {}, 0
    for kind, params in FUSED_KINDS.items():
        offsets[kind] = at
        at += 2 + len(params)
    return offsets


#: Where each kind's block ``[present, weight, params...]`` starts in the packed vector.
OFFSETS = _offsets()
#: Length of the packed coefficient vector.
COEFFICIENTS = sum(2 + len(params) for params in FUSED_KINDS.values())


@dataclass(frozen=True)
class FusedTerm:
    """A reward term the engine computes: one of :data:`FUSED_KINDS` and its parameters.

    Attributes:
        kind: a key of :data:`FUSED_KINDS`.
        params: the kind's parameters, in the order :data:`FUSED_KINDS` lists them.
    """

    kind: str
    params: tuple[float, ...]

    def __post_init__(self):
        if self.kind not in FUSED_KINDS:
            raise ValueError(f"fused reward kind {self.kind!r} is not known; allowed: {', '.join(FUSED_KINDS)}")
        names = FUSED_KINDS[self.kind]
        if len(self.params) != len(names):
            raise ValueError(f"fused reward {self.kind!r} takes {len(names)} parameters ({', '.join(names)}), "
                             f"got {len(self.params)}")


def pack(terms: list[tuple[str, float, FusedTerm]]) -> np.ndarray:
    """float32 [:data:`COEFFICIENTS`]: the kernel's vector for ``(label, weight, term)`` triples.

    Raises:
        ValueError: naming both labels when one kind is listed twice (give it one weight instead).
    """
    packed = np.zeros(COEFFICIENTS, np.float32)
    seen: dict[str, str] = {}
    for label, weight, term in terms:
        if term.kind in seen:
            raise ValueError(f"reward terms {seen[term.kind]!r} and {label!r} are both {term.kind!r}; "
                             "list it once with the sum of their weights")
        seen[term.kind] = label
        at = OFFSETS[term.kind]
        packed[at] = 1.0
        packed[at + 1] = weight
        packed[at + 2:at + 2 + len(term.params)] = term.params
    return packed


def is_empty(packed) -> bool:
    """True when no kind is present in a packed vector."""
    return not any(float(packed[OFFSETS[kind]]) for kind in FUSED_KINDS)


#: SPEC's reward (paper eq. 6-9) with the paper's weights, packed: the default of a bare simulator.
PAPER = pack([("exploration", 1.0, FusedTerm("exploration", (0.5,))),
              ("reexploration", 1.0, FusedTerm("reexploration", (0.01, -1.0, 0.1))),
              ("collision", 1.0, FusedTerm("collision", (3.0,))),
              ("pheromone", 1.0, FusedTerm("pheromone", (0.1, 0.1)))])
