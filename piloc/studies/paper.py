"""The paper's reported numbers (SPEC "Paper figures to compare against"), beside which ours are shown.

SR is a fraction here (0.956 for 95.6%). Numbers the paper does not give
are absent, never guessed.
"""

from __future__ import annotations

#: Table 1: method -> SR, AS, SV, ANTO.
COMPARISON = {
    "PILOC": {"SR": 0.956, "AS": 129.08, "SV": 2897.15, "ANTO": 5.716},
    "IPPO": {"SR": 0.872, "AS": 158.00, "SV": 3190.97, "ANTO": 5.148},
    "MASAC": {"SR": 0.740, "AS": 174.80, "SV": 2995.33, "ANTO": 4.344},
    "QMIX": {"SR": 0.628, "AS": 189.64, "SV": 3232.90, "ANTO": 5.40},
    "Frontier": {"SR": 0.184, "AS": 225.14, "SV": 4948.43, "ANTO": 3.82},
}

#: Figure 6: experiment config name -> (label, SR, AS); the full model's are table 1's.
ABLATION = {
    "piloc-com-ph": ("neither (PILOC-com-ph)", {"SR": 0.816, "AS": 170.0}),
    "piloc-ph": ("comm only (PILOC-ph)", {"SR": 0.888, "AS": 146.55}),
    "piloc-com": ("pheromone only (PILOC-com)", {"SR": 0.912, "AS": 139.28}),
    "piloc": ("full (PILOC)", {"SR": 0.956, "AS": 129.08}),
}

#: Figure 7 (text of section 5.4): agents -> what the paper states. 100% SR from 4
#: agents on; AS "from 123.51 down to 59.01" over 2..5 agents. (Table 1 gives AS 129.08
#: for 2 agents; the paper does not say why the two differ.)
SCALABILITY = {
    2: {"AS": 123.51},
    3: {},
    4: {"SR": 1.0},
    5: {"SR": 1.0, "AS": 59.01},
}


def comparison_row(method: str) -> dict:
    """Table 1's numbers for a method label (case-insensitive, "+ hybrid" ignored); {} if absent."""
    base = method.split("+")[0].strip().lower()
    for name, values in COMPARISON.items():
        if name.lower() == base:
            return values
    return {}
