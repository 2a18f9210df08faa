"""The step's tally: how it left each episode, and the fused reward terms (``piloc.sim.reward``).

This module must not use ``from __future__ import annotations``: Taichi reads
the annotations of its functions as types.
"""

import taichi as ti

from piloc.sim import reward as R
from piloc.sim.kernels.layout import (  # noqa: F401 - names the kernels read
    AGENT_COLLIDED,
    AGENT_FOUND,
    AGENT_PHEROMONE,
    AGENT_PHEROMONE_BEFORE,
    AGENT_REEXPLORE,
    AGENT_REVEALED,
    END_RUNNING,
    END_TERMINATED,
    END_TRUNCATED,
    ENV_END,
    ENV_FOUND,
    ENV_T,
)


def build(L):
    """This phase's functions for the layout ``L`` (:func:`piloc.sim.kernels.layout.build`)."""
    U, G = L.U, L.G

    E, RE, CO, PH, TF = (R.OFFSETS[kind] for kind in R.FUSED_KINDS)

    @ti.func
    def tally_env(b, max_steps, fused_reward, env_info: ti.template(), agent_ints: ti.template(),
                  agent_floats: ti.template(), reward: ti.template(), coef: ti.template()):
        """After a step's sensing (which counted the targets found so far): how the
        step left the episode, and (``fused_reward``) the fused reward terms per agent,
        ``piloc.sim.reward`` operation for operation in float32."""
        end = END_RUNNING
        if env_info[b, ENV_FOUND] == G:
            end = END_TERMINATED
        elif env_info[b, ENV_T] >= max_steps:
            end = END_TRUNCATED
        env_info[b, ENV_END] = end
        if fused_reward:
            for i in ti.static(range(U)):
                revealed = ti.f32(agent_ints[b, i, AGENT_REVEALED])
                reexplore = coef[RE + 4]
                if agent_ints[b, i, AGENT_FOUND] <= 0:
                    reexplore = coef[RE + 2] * agent_floats[b, i, AGENT_REEXPLORE] + coef[RE + 3]
                before = agent_floats[b, i, AGENT_PHEROMONE_BEFORE]
                drop = before - agent_floats[b, i, AGENT_PHEROMONE]
                relative = ti.f32(0.0)
                if before > 0:
                    relative = drop / before
                values = ti.Vector([coef[E + 2] * revealed, reexplore,
                                    -coef[CO + 2] * ti.f32(agent_ints[b, i, AGENT_COLLIDED]),
                                    coef[PH + 2] * relative + coef[PH + 3] * drop,
                                    coef[TF + 2] * ti.f32(agent_ints[b, i, AGENT_FOUND])], dt=ti.f32)
                # Weighted sum of the present terms in FUSED_KINDS order; the first one
                # present starts it (no "0 +"), as a torch sum of the same terms would.
                total, started = ti.f32(0.0), 0
                for k in ti.static(range(5)):
                    at = ti.static((E, RE, CO, PH, TF)[k])
                    if coef[at] != 0:
                        weighted = coef[at + 1] * values[k]
                        total = ti.select(started != 0, total + weighted, weighted)
                        started = 1
                reward[b, i] = total

    return tally_env
