"""What the evaluator drives: the :class:`Policy` protocol and the built-in policies.

A policy acts for every agent of a batched :class:`piloc.env.PilocEnv`:

* ``name``: a short label for tables.
* ``reset(env, mask)``: called after ``env.reset``; ``mask`` uint8 [B] marks
  the environments whose episode (re)started.
* ``act(observation, env) -> integer tensor [B, U]``: actions 0..3 for the
  observation dict that ``env.reset``/``env.step`` returned (see
  :mod:`piloc.env` for its keys and shapes). Called for every environment,
  also the finished (frozen) ones, whose actions the env ignores.

:data:`POLICIES` maps the names the command line takes to factories
``factory(checkpoint: str | None, seed: int, deterministic: bool, device: str) -> Policy``;
:func:`make_policy` calls them.

Trained checkpoints load through ``piloc.train.policy.load_policy(path, device=...)``,
which must return an object with ``act(observation: dict[str, Tensor],
deterministic: bool) -> int64 tensor [B, U]`` (the trainer's contract).
"""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import Protocol, runtime_checkable

import torch

from piloc.sim import hashing

#: Purpose key of the random policy's draws (see piloc.sim.hashing; 1..5 are the world's).
PURPOSE_RANDOM_POLICY = hashing.PURPOSE_RANDOM_POLICY
#: Purpose key of the draws a checkpoint policy samples its actions at.
PURPOSE_POLICY_SAMPLE = hashing.PURPOSE_POLICY_SAMPLE


@runtime_checkable
class Policy(Protocol):
    """The evaluator's view of a policy (module doc)."""

    name: str

    def reset(self, env, mask: torch.Tensor) -> None: ...

    def act(self, observation: dict[str, torch.Tensor], env) -> torch.Tensor: ...


class RandomPolicy:
    """Uniform random actions from the counter hash of (env seed, step, agent, policy seed).

    An environment's actions depend only on its own seed and step, never on
    its batch position, so results do not change with the batch size.
    """

    name = "random"

    def __init__(self, seed: int = 0):
        self.seed = int(seed) & 0xFFFF

    def reset(self, env, mask: torch.Tensor) -> None:
        pass

    def act(self, observation, env) -> torch.Tensor:
        return (agent_step_hash(env, hashing.stream(PURPOSE_RANDOM_POLICY, self.seed)) % 4).to(torch.int32)


def agent_step_hash(env, key: int) -> torch.Tensor:
    """int64 [B, U] in [0, 2**32): the counter hash of (env seed, step, agent, ``key``), one per agent.

    The draws of the random policy and of sampled checkpoint policies: they
    depend on an environment's own seed and step, never on its batch position.
    """
    from piloc.sim import kernels as K

    info = env.sim.env_info.to(torch.int64)
    agents = torch.arange(env.n_agents, dtype=torch.int64, device=info.device)
    return hashing.hash4_tensor((info[:, K.ENV_SEED] & hashing.MASK32)[:, None], info[:, K.ENV_T][:, None],
                                agents[None, :], key)


class FrontierBaseline:
    """The Frontier baseline (:class:`piloc.eval.frontier.FrontierPolicy`) behind the :class:`Policy` protocol.

    The planner reads the simulator's state, not the observation; it is
    built for the env on the first :meth:`reset` (and rebuilt for a new env).
    """

    name = "frontier"

    def __init__(self, **options):
        self.options = options
        self._env = None
        self._planner = None

    def reset(self, env, mask: torch.Tensor) -> None:
        if env is not self._env:
            from piloc.eval.frontier import FrontierPolicy

            self._env, self._planner = env, FrontierPolicy(env.sim, **self.options)
        self._planner.reset(mask)

    def act(self, observation, env) -> torch.Tensor:
        if self._planner is None or env is not self._env:
            raise RuntimeError("FrontierBaseline.act() called before reset(env, mask) for this env")
        return self._planner.act()


class CheckpointPolicy:
    """A trained policy loaded with ``piloc.train.policy.load_policy(path)``.

    Sampled actions come from the counter hash of (environment seed, step,
    agent, ``seed``), as the random policy's do, when the loaded policy takes
    ``draws`` (piloc's does): an episode is then the same whatever batch it is
    played in, so ``piloc render`` shows exactly the episode the evaluator
    counted. A loaded policy without ``draws`` samples from its own generator.

    Args:
        path: the checkpoint file.
        deterministic: greedy actions (True) or sampled ones.
        name: table label; default the file's stem.
        device: where the network computes, "cpu" or "cuda" (``eval.device``).
        seed: the sampling stream (the evaluator passes ``eval.seed``).
    """

    def __init__(self, path: str, deterministic: bool = False, name: str | None = None, device: str = "cpu",
                 seed: int = 0):
        self.path = str(path)
        if not Path(self.path).is_file():
            raise FileNotFoundError(f"checkpoint {self.path} does not exist; train one with the trainer or give --checkpoint PATH")
        self.deterministic = bool(deterministic)
        self.name = name or Path(self.path).stem
        self.loaded = load_checkpoint(self.path, device)
        self.seed = int(seed) & 0xFFFF
        self._takes_draws = "draws" in inspect.signature(self.loaded.act).parameters
        # How the network was trained to see observation["goal_hint"]; the evaluator builds
        # its environment to match (env_options).
        hint = goal_hint_settings(getattr(self.loaded, "model", None))
        #: The network reads the Frontier goal hint (plan_hint_source=frontier-goal).
        self.reads_goal_hint = hint["reads_goal_hint"]
        #: The first episode step whose goal hint it was trained to see (plan_hint_from).
        self.goal_hint_from = hint["goal_hint_from"]
        #: Whether the hint's goals are chosen afresh when it is first shown (plan_hint_fresh).
        self.goal_hint_fresh = hint["goal_hint_fresh"]
        #: Whether the hint is shown only where its goal is a frontier (plan_hint_frontier_only).
        self.goal_hint_frontier_only = hint["goal_hint_frontier_only"]

    def reset(self, env, mask: torch.Tensor) -> None:
        if hasattr(self.loaded, "reset"):
            self.loaded.reset(mask)

    def act(self, observation, env) -> torch.Tensor:
        with torch.no_grad():
            if self.deterministic or not self._takes_draws:
                return self.loaded.act(observation, deterministic=self.deterministic)
            return self.loaded.act(observation, deterministic=False, draws=sample_draws(env, self.seed))


def goal_hint_settings(model) -> dict:
    """How a trained network reads the Frontier goal hint, as the policy attributes :func:`env_options` reads.

    Returns:
        ``reads_goal_hint`` (``plan_hint_source=frontier-goal``), ``goal_hint_from``
        (the first episode step it was trained to see it, ``plan_hint_from``),
        ``goal_hint_fresh`` (its goals chosen when first shown, ``plan_hint_fresh``)
        and ``goal_hint_frontier_only`` (shown only where its goal is a frontier,
        ``plan_hint_frontier_only``); the defaults for a network without them.
    """
    return {
        "reads_goal_hint": getattr(model, "hint_source", None) == "frontier-goal",
        "goal_hint_from": int(getattr(model, "hint_from", 0)),
        "goal_hint_fresh": bool(getattr(model, "hint_fresh", False)),
        "goal_hint_frontier_only": bool(getattr(model, "hint_frontier_only", False)),
    }


#: The goal-hint settings policies sharing one environment must agree on: the
#: make_env option, the policy attribute holding it, its value for a policy
#: without it, and how a disagreement reads.
_GOAL_HINT_SETTINGS = (
    ("goal_hint_from", "goal_hint_from", None,
     "the policies read the goal hint from different steps ({values}, plan_hint_from); one environment shows it "
     "from one step only"),
    ("goal_hint_fresh", "goal_hint_fresh", False,
     "some of the policies read a goal hint whose goals are chosen when it is first shown (plan_hint_fresh) and "
     "some one whose goals are held from the start; one environment plans it one way"),
    ("goal_hint_frontier_only", "goal_hint_frontier_only", False,
     "some of the policies read a goal hint shown only where its goal is a frontier (plan_hint_frontier_only) and "
     "some one shown wherever it has a goal; one environment shows it one way"),
)


def env_options(*policies) -> dict:
    """The :func:`piloc.env.build.make_env` options an environment needs to play ``policies``.

    A network that reads the Frontier goal hint (``plan_hint_source=frontier-goal``)
    gets it whatever the experiment's model, planned and shown as it was
    trained (``plan_hint_from``, ``plan_hint_fresh``, ``plan_hint_frontier_only``);
    other policies need nothing. Policies that share one environment must
    agree on each of those settings.

    Raises:
        ValueError: when the policies disagree on one of them.
    """
    hinted = [policy for policy in policies if getattr(policy, "reads_goal_hint", False)]
    if not hinted:
        return {}
    options = {"goal_hint": True}
    for option, attribute, default, disagreement in _GOAL_HINT_SETTINGS:
        values = {getattr(policy, attribute, default) for policy in hinted}
        if len(values) > 1:
            raise ValueError(disagreement.format(values=sorted(values, key=str)) + ", so play them separately")
        options[option] = values.pop()
    return options


def sample_draws(env, seed: int) -> torch.Tensor:
    """float64 [B, U] uniforms in [0, 1): the draws a sampled policy of sampling stream ``seed`` acts at this step.

    Hashed from (environment seed, step, agent, ``seed``), so an episode's
    actions do not depend on the batch it is played in.
    """
    hashed = agent_step_hash(env, hashing.stream(PURPOSE_POLICY_SAMPLE, int(seed) & 0xFFFF))
    return hashed.to(torch.float64) / float(1 << 32)


def load_checkpoint(path: str, device: str = "cpu"):
    """``piloc.train.policy.load_policy(path, device=device)``, with a clear error while the trainer lacks it."""
    try:
        from piloc.train.policy import load_policy
    except ImportError as error:
        raise RuntimeError(
            f"cannot load checkpoint {path}: piloc.train.policy.load_policy is not available ({error}); "
            "evaluate --policy frontier or random instead"
        ) from error
    return load_policy(path, device=device)


def _random(checkpoint, seed, deterministic, device):
    return RandomPolicy(seed)


def _frontier(checkpoint, seed, deterministic, device):
    return FrontierBaseline()


def _omniscient(checkpoint, seed, deterministic, device):
    from piloc.eval.omniscient import OmniscientReference

    return OmniscientReference()


def _checkpoint(checkpoint, seed, deterministic, device):
    if not checkpoint:
        raise ValueError("policy 'checkpoint' needs a checkpoint path (--checkpoint PATH)")
    return CheckpointPolicy(checkpoint, deterministic=deterministic, device=device, seed=seed)


#: Policy factories by command-line name: ``factory(checkpoint, seed, deterministic, device) -> Policy``.
POLICIES = {"random": _random, "frontier": _frontier, "omniscient": _omniscient, "checkpoint": _checkpoint}


def make_policy(name: str, checkpoint: str | None = None, seed: int = 0, deterministic: bool = False,
                device: str = "cpu"):
    """Build the policy called ``name`` (a key of :data:`POLICIES`); a network computes on ``device``."""
    if name not in POLICIES:
        raise ValueError(f"policy {name!r} is not known; allowed: {', '.join(POLICIES)}")
    return POLICIES[name](checkpoint, seed, deterministic, device)
