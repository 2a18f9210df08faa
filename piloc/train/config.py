"""Trainer settings: :class:`TrainConfig` (MAPPO, curriculum, run) and :class:`NetworkConfig`.

Every field is a config key (``train.<field>``, ``train.network.<field>``);
the comment above each field says what it does and, where it matters, where
the default comes from (CleanRL's PPO, the MAPPO reference implementation,
or the paper).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from piloc.validation import ConfigError, allowed, check_fields

CRITIC_INPUTS = ("state", "state+local", "local")
#: The models ``train.network.model`` chooses from (``configs/model/``).
MODELS = ("egocentric", "paper")
PRECISIONS = ("auto", "float32", "bfloat16")
#: Torch devices of the networks (piloc.train.device).
DEVICES = ("cpu", "cuda")
#: The trainers ``train.algo`` chooses from (``configs/algo/``).
ALGOS = ("mappo", "qmix", "masac")
TARGET_UPDATES = ("polyak", "hard")
#: What ``train.imitation_teaches`` lets the imitation term train.
IMITATION_TEACHES = ("policy", "hint-weight")
#: What ``train.trainable`` lets a run train (piloc.train.warm_start).
TRAINABLE = ("all", "late-head")


@dataclass
class PaperModelConfig:
    """Widths of the paper's network (``model=paper``; layout in :mod:`piloc.train.network`)."""

    #: Side of the square patches the first convolution reads (kernel = stride).
    #: 4 turns a 60x60 map into 15x15 features; 1 means a 3x3 stride-1 first conv.
    patch: int = field(default=4, metadata=allowed(1))
    #: Output channels of each map encoder's convolutions, in order (at least one).
    #: The first reads the patch grid: a (3*patch)-wide conv with stride ``patch``.
    conv_channels: tuple[int, ...] = field(default=(32,), metadata=allowed(1, each=True))
    #: Width of the FC layer applied along the channel axis of the conv features.
    mixed_channels: int = field(default=32, metadata=allowed(1))
    #: Width of the FC layer applied along the (transposed) position axis.
    mixed_positions: int = field(default=16, metadata=allowed(1))
    #: Conv channels of the pheromone-window encoder (11x11 input, no patching;
    #: 3x3 stride-1 convs), in order (at least one).
    pheromone_channels: tuple[int, ...] = field(default=(16, 16), metadata=allowed(1, each=True))
    #: Position-axis FC width of the pheromone encoder.
    pheromone_positions: int = field(default=8, metadata=allowed(1))
    #: Hidden width of the actor and critic output heads (one ReLU layer each).
    hidden: int = field(default=128, metadata=allowed(1))

    def validate(self) -> "PaperModelConfig":
        check_fields(self, "train.network.paper")
        return self

@dataclass
class EgocentricModelConfig:
    """Widths of the egocentric network (``model=egocentric``; layout in :mod:`piloc.train.egocentric`)."""

    #: The local view is (2 * local_radius + 1) cells wide, centred on the agent.
    local_radius: int = field(default=10, metadata=allowed(1))
    #: Output channels of the local view's 3x3 convolutions, in order.
    local_channels: tuple[int, ...] = field(default=(16, 32, 32), metadata=allowed(1, each=True))
    #: Stride of each of those convolutions (one per entry of local_channels).
    local_strides: tuple[int, ...] = field(default=(1, 2, 2), metadata=allowed(1, each=True))
    #: Side, in cells, of the blocks the coarse view averages.
    coarse_block: int = field(default=4, metadata=allowed(1))
    #: The coarse view is coarse_window x coarse_window blocks (odd), centred on the
    #: agent; 31 blocks of 4 cells reach every cell of a 60x60 map from anywhere.
    coarse_window: int = field(default=31, metadata=allowed(1))
    #: Output channels of the coarse view's 3x3 convolutions, in order.
    coarse_channels: tuple[int, ...] = field(default=(16, 32, 32), metadata=allowed(1, each=True))
    #: Stride of each of those convolutions (31 -> 16 -> 8 -> 4 blocks).
    coarse_strides: tuple[int, ...] = field(default=(2, 2, 2), metadata=allowed(1, each=True))
    #: Units each view's encoder ends with (an FC layer on its flattened convs).
    features: int = field(default=256, metadata=allowed(1))
    #: Width of the hidden layer after the views are concatenated.
    hidden: int = field(default=256, metadata=allowed(1))
    #: Give the actor the plan hint: the first move of a shortest path on its own
    #: map to its nearest frontier, or to its stalest cell once none is left
    #: (piloc.train.plan_hint), as four more inputs beside the views.
    plan_hint: bool = False
    #: With plan_hint: the starting value of a learned weight that also adds the
    #: one-hot hint to the actor's logits, so that "follow the hint" is where
    #: training starts (2.0: about 0.7 of the moves at first). 0 adds no weight:
    #: the hint is then only an input.
    plan_hint_bias: float = field(default=0.0, metadata=allowed(0.0))
    #: Where the plan hint comes from: "own-map" (piloc.train.plan_hint: nearest
    #: frontier, searched anew each step, no memory) or "frontier-goal" (the next
    #: move of the Frontier baseline's planner, run by the environment beside the
    #: policy: a goal held until it is seen, goals claimed between agents that can
    #: talk; observation["goal_hint"], piloc.env.goal_hint).
    plan_hint_source: str = field(default="own-map", metadata=allowed(choices=("own-map", "frontier-goal")))
    #: With plan_hint_source=frontier-goal: the first episode step whose observation
    #: shows the goal hint (all zeros before it). Until then, and for agents the
    #: planner gives no goal, the actor reads the own-map hint, as the default model
    #: does: the policy plays as the default early and reads the planner only late,
    #: where the late-frontier fallback would take over
    #: (model=egocentric-lean-goal-late: 75). 0 shows the goal hint every step.
    plan_hint_from: int = field(default=0, metadata=allowed(0))
    #: With plan_hint_from above 0: the planner forgets its goals until the hint is
    #: shown, so at plan_hint_from it chooses them afresh, as the late-frontier
    #: fallback does at its ``after``, and from then on its move is that fallback's
    #: move, step for step. False keeps the goals it held from the episode's start
    #: (chosen where the policy had walked the agent by then).
    plan_hint_fresh: bool = False
    #: With plan_hint_from above 0 and a plan_hint_bias: the actor also reads one
    #: more input, 1 where its hint is the planner's move and 0 where it is the
    #: own-map hint, and adds each kind of hint to its logits with its own learned
    #: weight. The network can then tell the episode's planner part from its own
    #: part and follow each as much as it pays (model=egocentric-lean-goal-switch).
    plan_hint_flag: bool = False
    #: With plan_hint_flag: the samples shown the planner's move get their own
    #: output layer, reading the network's features through a stop-gradient, so
    #: what trains the late play (train.imitation_weight) never reaches the layers
    #: of the early play (model=egocentric-lean-goal-head).
    plan_hint_late_head: bool = False
    #: With plan_hint_from above 0: show the planner's move only to agents whose
    #: goal is a frontier, exactly the agents the late-frontier fallback takes
    #: over. An agent whose planner walks to its stalest cell (its map has no
    #: reachable frontier left) reads the own-map hint and plays on its own, as
    #: under that fallback, where the policy's search of the seen map beats the
    #: walk to the stalest cell (model=egocentric-lean-frontier-head). False shows
    #: every agent with a goal the planner's move.
    plan_hint_frontier_only: bool = False
    #: Add a frontier channel to each of the actor's views: 1 on the local view's
    #: known-free cells with an unknown on-grid 4-neighbour, and on the coarse view's
    #: blocks holding such a cell (piloc.train.view_kernels). The coarse view's means
    #: wash a doorway one or two cells wide out of its 4x4 block; this keeps it.
    frontier_channel: bool = False

    def validate(self) -> "EgocentricModelConfig":
        check_fields(self, "train.network.egocentric")
        if self.plan_hint_source != "own-map" and not self.plan_hint:
            raise ConfigError(f"train.network.egocentric.plan_hint_source={self.plan_hint_source!r} chooses where the "
                              "plan hint comes from, so it needs plan_hint=true")
        if self.plan_hint_from and self.plan_hint_source != "frontier-goal":
            raise ConfigError(f"train.network.egocentric.plan_hint_from={self.plan_hint_from} delays the Frontier goal "
                              "hint, so it needs plan_hint_source=frontier-goal (model=egocentric-lean-goal-late "
                              "sets both)")
        if self.plan_hint_fresh and not self.plan_hint_from:
            raise ConfigError("train.network.egocentric.plan_hint_fresh=true makes the planner choose its goals afresh "
                              "when the hint is first shown, so it needs plan_hint_from above 0 "
                              "(model=egocentric-lean-goal-late sets 75)")
        if self.plan_hint_flag and not (self.plan_hint_from and self.plan_hint_bias):
            raise ConfigError("train.network.egocentric.plan_hint_flag=true tells the planner's hint from the own-map "
                              f"hint, so it needs plan_hint_from above 0 (got {self.plan_hint_from}) and a "
                              f"plan_hint_bias above 0 (got {self.plan_hint_bias}); "
                              "model=egocentric-lean-goal-switch sets all three")
        if self.plan_hint_frontier_only and not self.plan_hint_from:
            raise ConfigError("train.network.egocentric.plan_hint_frontier_only=true shows the planner's move late in "
                              "an episode only where its goal is a frontier, so it needs plan_hint_from above 0 "
                              "(model=egocentric-lean-frontier-head sets 75)")
        if self.plan_hint_late_head and not self.plan_hint_flag:
            raise ConfigError("train.network.egocentric.plan_hint_late_head=true gives the samples shown the planner's "
                              "move their own output layer, so it needs plan_hint_flag=true "
                              "(model=egocentric-lean-goal-head sets both)")
        if self.plan_hint_bias and not self.plan_hint:
            raise ConfigError(f"train.network.egocentric.plan_hint_bias={self.plan_hint_bias} adds the plan hint to "
                              "the logits, so it needs plan_hint=true (model=egocentric-hint-bias sets both)")
        for view in ("local", "coarse"):
            channels, strides = getattr(self, f"{view}_channels"), getattr(self, f"{view}_strides")
            if len(tuple(channels)) != len(tuple(strides)):
                raise ConfigError(
                    f"train.network.egocentric.{view}_strides={list(strides)} must give one stride per entry of "
                    f"{view}_channels={list(channels)}"
                )
        if self.coarse_window % 2 == 0:
            raise ConfigError(f"train.network.egocentric.coarse_window={self.coarse_window} must be odd, so the "
                              "agent's block is the centre one")
        return self

@dataclass
class NetworkConfig:
    """Which actor-critic network to train, and its settings (the ``model`` config group)."""

    #: "egocentric" (views centred on the agent; the default, piloc.train.egocentric) or
    #: "paper" (the paper's whole-map network, piloc.train.network).
    model: str = field(default="egocentric", metadata=allowed(choices=MODELS))
    #: Refuse moves into cells the agent's own M_o marks as obstacles, and off the
    #: grid, wherever the policy's distribution is used (rollout, ratio, entropy,
    #: evaluation). A masked policy never collides.
    action_mask: bool = True
    #: What the critic reads. "state": the global state (CTDE, MAPPO) plus a marker
    #: of the agent's own cell so per-agent rewards can be told apart; "state+local"
    #: (paper model only): that plus the agent's own observation; "local": only the
    #: agent's own observation (the IPPO baseline).
    critic_input: str = field(default="state", metadata=allowed(choices=CRITIC_INPUTS))
    #: Give a state critic two numbers besides the maps: the fraction of targets
    #: still to find and the step count / world.max_steps.
    critic_scalars: bool = True
    #: Settings of model=paper.
    paper: PaperModelConfig = field(default_factory=PaperModelConfig)
    #: Settings of model=egocentric.
    egocentric: EgocentricModelConfig = field(default_factory=EgocentricModelConfig)

    def validate(self) -> "NetworkConfig":
        check_fields(self, "train.network")
        if self.model == "egocentric" and self.critic_input == "state+local":
            raise ConfigError("train.network.critic_input='state+local' is for model=paper; the egocentric critic "
                              "takes 'state' or 'local'")
        self.paper.validate()
        self.egocentric.validate()
        return self

    @classmethod
    def from_dict(cls, values: dict) -> "NetworkConfig":
        """A NetworkConfig from ``dataclasses.asdict`` output, also the flat paper-model dicts of piloc 0.1."""
        values = dict(values)
        if "model" not in values:  # written before models were a choice: the paper network, unmasked
            paper = {key: values.pop(key) for key in list(values) if key in PaperModelConfig.__dataclass_fields__}
            return cls(model="paper", action_mask=False, critic_scalars=False,
                       critic_input=values.get("critic_input", "state"), paper=PaperModelConfig(**paper))
        paper = PaperModelConfig(**values.pop("paper", {}))
        egocentric = EgocentricModelConfig(**values.pop("egocentric", {}))
        return cls(paper=paper, egocentric=egocentric, **values)


@dataclass
class OffPolicyConfig:
    """Replay and update settings shared by QMIX and MASAC (``train.offpolicy``; :mod:`piloc.train.offpolicy`)."""

    #: Rows the replay buffer keeps: env steps of all train.num_envs environments, so it
    #: holds replay_capacity * num_envs * n_agents agent-steps (about 18.5 kB each with
    #: 2 agents on 60x60 maps: 1024 rows of 64 environments are 2.4 GB).
    replay_capacity: int = field(default=1024, metadata=allowed(2))
    #: Transitions (one environment step, all its agents) per gradient step.
    batch_size: int = field(default=256, metadata=allowed(1))
    #: Gradient steps after each rollout of train.rollout_length steps.
    gradient_steps: int = field(default=16, metadata=allowed(1))
    #: No gradient step before the buffer holds this many rows.
    learning_starts: int = field(default=64, metadata=allowed(2))
    #: Steps of the n-step return (1: one-step TD targets).
    n_step: int = field(default=1, metadata=allowed(1))
    #: "polyak": target weights move by ``tau`` after every gradient step; "hard": they
    #: are copied every ``target_update_every`` gradient steps.
    target_update: str = field(default="polyak", metadata=allowed(choices=TARGET_UPDATES))
    #: Polyak rate.
    tau: float = field(default=0.005, metadata=allowed(0.0, 1.0, low_open=True))
    #: Gradient steps between hard target copies.
    target_update_every: int = field(default=200, metadata=allowed(1))
    #: Gradient norm clip of the off-policy losses (pymarl's QMIX uses 10).
    max_grad_norm: float = field(default=10.0, metadata=allowed(0.0, low_open=True))

    def validate(self) -> "OffPolicyConfig":
        check_fields(self, "train.offpolicy")
        if self.learning_starts > self.replay_capacity:
            raise ConfigError(f"train.offpolicy.learning_starts={self.learning_starts} is more than the "
                              f"replay_capacity={self.replay_capacity} rows the buffer can hold")
        return self


@dataclass
class QmixConfig:
    """QMIX settings (``train.qmix``; :mod:`piloc.train.qmix`)."""

    #: Width of the mixing network's hidden layer (pymarl's 32).
    mixing_embed: int = field(default=32, metadata=allowed(1))
    #: Side of the blocks the mixer's view of the global state averages (a 60x60 state
    #: becomes 4 planes of 15x15 means).
    state_block: int = field(default=4, metadata=allowed(1))
    #: Epsilon-greedy exploration: epsilon falls linearly from start to end over
    #: epsilon_env_steps environment steps. Random moves are drawn among allowed ones.
    epsilon_start: float = field(default=1.0, metadata=allowed(0.0, 1.0))
    epsilon_end: float = field(default=0.05, metadata=allowed(0.0, 1.0))
    epsilon_env_steps: int = field(default=100_000, metadata=allowed(1))
    #: Double Q-learning: the online network picks the next action, the target network values it.
    double_q: bool = True

    def validate(self) -> "QmixConfig":
        check_fields(self, "train.qmix")
        return self


@dataclass
class MasacConfig:
    """MASAC settings (``train.masac``; :mod:`piloc.train.masac`)."""

    #: Initial entropy temperature alpha.
    alpha_init: float = field(default=0.1, metadata=allowed(0.0, low_open=True))
    #: Tune alpha so the policy's entropy tracks target_entropy_ratio * log(allowed moves).
    autotune_alpha: bool = True
    #: The entropy target as a share of the largest entropy of each state's allowed moves.
    target_entropy_ratio: float = field(default=0.5, metadata=allowed(0.0, 1.0, low_open=True))
    #: Adam learning rate of log(alpha).
    alpha_lr: float = field(default=3e-4, metadata=allowed(0.0, low_open=True))

    def validate(self) -> "MasacConfig":
        check_fields(self, "train.masac")
        return self


@dataclass
class TrainConfig:
    """MAPPO training of one shared actor and one shared critic (paper 4.7 and 5.1)."""

    # ------------------------------------------------------------ budget
    #: Stop after this many environment steps (one step of one environment; each
    #: covers ``n_agents`` agent-steps). Rounded up to whole updates.
    total_env_steps: int = field(default=20_000_000, metadata=allowed(1))
    #: Also stop once the run's wall time (all resumed parts together) reaches this many
    #: minutes, after the update that crosses it (0: no time limit). The run's budget is
    #: then what it reached, recorded in metrics.csv; rerun it with that total_env_steps.
    time_limit_minutes: float = field(default=0.0, metadata=allowed(0.0))
    #: Environments stepped together (the batch of the simulator).
    num_envs: int = field(default=64, metadata=allowed(1))
    #: Steps per environment per update; one update trains on num_envs * rollout_length
    #: environment steps (times n_agents samples).
    rollout_length: int = field(default=32, metadata=allowed(1))

    # ------------------------------------------------------------ optimiser
    #: Adam learning rate of the actor.
    lr: float = field(default=5e-4, metadata=allowed(0.0, low_open=True))
    #: Adam learning rate of the critic (MAPPO trains the critic with its own rate).
    critic_lr: float = field(default=5e-4, metadata=allowed(0.0, low_open=True))
    #: Adam epsilon (MAPPO's 1e-5).
    adam_eps: float = field(default=1e-5, metadata=allowed(0.0, low_open=True))
    #: Decay both learning rates linearly to 0 over total_env_steps (CleanRL's anneal_lr).
    anneal_lr: bool = False
    #: Passes over each rollout (PPO epochs). One, not CleanRL's 4: the simulator
    #: costs ~2% of training, so fresh samples are cheaper than extra passes over old
    #: ones (each pass costs about three rollout forward passes); one epoch of 16
    #: minibatches learned as well as two of 8 in an hour and ran more agent-steps
    #: (docs/how-to/train.md, "One epoch of 16 minibatches, an hour").
    epochs: int = field(default=1, metadata=allowed(1))
    #: Minibatches per epoch; each holds whole environment steps (all agents of one
    #: environment at one time). 16 (128 environment steps, 256 agent-samples each)
    #: gives 16 optimiser steps per update: with 2 per epoch the policy barely moved
    #: (KL per update ~0.001, entropy stuck near its maximum; docs/how-to/train.md).
    minibatches: int = field(default=16, metadata=allowed(1))
    #: Gradient norm clip, applied to the actor and the critic separately.
    max_grad_norm: float = field(default=0.5, metadata=allowed(0.0, low_open=True))

    # ------------------------------------------------------------ PPO losses
    #: Discount factor gamma (eq. 10).
    gamma: float = field(default=0.99, metadata=allowed(0.0, 1.0))
    #: GAE lambda. 1.0 is the paper's estimator (eq. 14): discounted rewards to the
    #: rollout end plus the discounted critic value there; 0.95 is MAPPO's default.
    gae_lambda: float = field(default=0.95, metadata=allowed(0.0, 1.0))
    #: Policy ratio clip epsilon (eq. 16).
    clip: float = field(default=0.2, metadata=allowed(0.0, low_open=True))
    #: Value clip epsilon (eq. 17), in the value normaliser's units; 0 disables it.
    value_clip: float = field(default=0.2, metadata=allowed(0.0))
    #: Weight of the entropy bonus.
    entropy_coef: float = field(default=0.01, metadata=allowed(0.0))
    #: Weight of the value loss in the total loss.
    value_coef: float = field(default=1.0, metadata=allowed(0.0))
    #: Normalise advantages to zero mean, unit std over each rollout.
    normalize_advantages: bool = True
    #: Train the critic on returns normalised by running statistics (MAPPO's ValueNorm).
    value_norm: bool = True
    #: Decay of the value normaliser's running mean and mean square, applied once per
    #: update (MAPPO's 0.99999 is applied per minibatch; 0.995 tracks the curriculum's
    #: growing returns over about 200 updates).
    value_norm_beta: float = field(default=0.995, metadata=allowed(0.0, 1.0, high_open=True))

    # ------------------------------------------------------------ curriculum (paper 5.1)
    #: Grow the episode step limit during training (it replaces world.max_steps, which
    #: stays the evaluation limit); off means world.max_steps throughout.
    curriculum: bool = True
    #: First episode step limit.
    curriculum_start: int = field(default=10, metadata=allowed(1))
    #: Added to the limit each time it grows.
    curriculum_increment: int = field(default=10, metadata=allowed(1))
    #: Largest limit; the limit stops growing there.
    curriculum_max: int = field(default=260, metadata=allowed(1))
    #: M: the limit grows after this many consecutive finished episodes without a new
    #: best episode return (the paper does not give M). Episode return = the sum over
    #: agents of the episode's rewards (the team return).
    curriculum_patience: int = field(default=200, metadata=allowed(1))
    #: Forget the best return each time the limit grows, so the next growth waits until
    #: learning stalls at the new limit. Off is SPEC's literal rule: with the paper's
    #: rewards an untrained team's return falls as episodes lengthen (re-exploration
    #: costs up to 1 per agent-step), so the best is often set at the first limits
    #: and the limit then grows every M episodes, like a schedule.
    curriculum_reset_best: bool = False
    #: End training once the limit has reached curriculum_max and then gone
    #: curriculum_patience episodes without improvement (the paper stops when the
    #: limit reaches 260; here the last limit also gets its M episodes).
    stop_at_curriculum_end: bool = False

    # ------------------------------------------------------------ failure replay (piloc.train.failure_replay)
    #: Chance that an episode start replays a failed scenario, when one waits: once the
    #: episode limit is the curriculum's last (or without a curriculum), a training
    #: episode that ends with targets still to find is kept and played again (same
    #: map, starts and target walks). 0 turns replay off.
    failure_replay: float = field(default=0.0, metadata=allowed(0.0, 1.0))
    #: Replays of one failed scenario at most (it leaves earlier once the team solves it).
    failure_replay_times: int = field(default=3, metadata=allowed(1))
    #: Failed scenarios kept waiting; the oldest goes when a new one arrives at a full store.
    failure_replay_capacity: int = field(default=256, metadata=allowed(1))

    # ------------------------------------------------------------ imitation of late Frontier (piloc.train.imitation)
    #: Weight of an imitation term in MAPPO's loss: on the rollout's samples from step
    #: ``imitation_after`` of an episode on where the Frontier planner run beside the
    #: policy (piloc.env.goal_hint) walks to a frontier, the cross-entropy of the policy
    #: against that planner's move: the late-frontier fallback's move when the planner
    #: chooses its goals at imitation_after (network.egocentric.plan_hint_fresh), a
    #: goal held from earlier in the episode otherwise. The policy then plays alone at
    #: evaluation. 0 turns it off; above 0 the training env
    #: plans the goal hint (piloc.env.build.make_env).
    imitation_weight: float = field(default=0.0, metadata=allowed(0.0))
    #: First episode step whose samples are imitated (late-frontier's ``after``).
    imitation_after: int = field(default=75, metadata=allowed(0))
    #: First update with the imitation term (0 and 1: from the first). Before it the
    #: run is plain MAPPO and labels nothing, so the policy learns its own play first
    #: and the term then teaches only the late moves on top of it; the run stays one
    #: run from scratch, resumable and bit-identical like any other.
    imitation_from_update: int = field(default=0, metadata=allowed(0))
    #: What the imitation term trains: "policy", the whole actor; or "hint-weight",
    #: only the learned weight of the planner's hint in the logits (the actor's
    #: ``goal_hint_weight``, network.egocentric.plan_hint_flag). With "hint-weight"
    #: the network's own layers learn from MAPPO's loss alone, so the early play
    #: is what PPO makes of it, and imitation only teaches how far to trust the
    #: planner's move where it is shown.
    imitation_teaches: str = field(default="policy", metadata=allowed(choices=IMITATION_TEACHES))
    #: Leave the imitated samples out of PPO's policy loss and entropy bonus: the
    #: late play then learns from the imitation term alone, the early play from PPO
    #: alone (the value loss still reads every sample). With
    #: network.egocentric.plan_hint_late_head each part also has its own output layer.
    imitation_replaces_ppo: bool = False

    # ------------------------------------------------------------ a second stage (piloc.train.warm_start)
    #: A policy file (a shipped NAME.pt, or a run's policy.pt, policy-best.pt or
    #: checkpoint.pt) whose weights the network starts from instead of a fresh
    #: initialisation; "" starts fresh. The network may add the late-head options
    #: (plan_hint_flag, plan_hint_late_head) to the file's: their weights start from
    #: the file's early ones, so the run first plays as the file did. MAPPO only.
    init_from: str = ""
    #: What the run trains: "all"; or "late-head", only the late head (out_late and
    #: goal_hint_weight of network.egocentric.plan_hint_late_head), every other weight
    #: frozen, so with the imitation term it teaches an init_from file's play late
    #: Frontier's moves without touching its early play.
    trainable: str = field(default="all", metadata=allowed(choices=TRAINABLE))

    # ------------------------------------------------------------ network
    network: NetworkConfig = field(default_factory=NetworkConfig)

    # ------------------------------------------------------------ algorithm
    #: The trainer: "mappo" (piloc.train.mappo, the paper's), "qmix" or "masac" (the
    #: off-policy baselines, piloc.train.offpolicy). The PPO settings above are MAPPO's;
    #: the off-policy trainers use lr, critic_lr, adam_eps, gamma, the curriculum, the
    #: network and the run settings, and their own sections below.
    algo: str = field(default="mappo", metadata=allowed(choices=ALGOS))
    offpolicy: OffPolicyConfig = field(default_factory=OffPolicyConfig)
    qmix: QmixConfig = field(default_factory=QmixConfig)
    masac: MasacConfig = field(default_factory=MasacConfig)

    # ------------------------------------------------------------ run
    #: Seeds the network initialisation, action sampling, minibatch order and the
    #: environments (env b starts from hashing.env_seed(seed, b)).
    seed: int = field(default=1, metadata=allowed(0))
    #: Arithmetic of the network's forward and backward passes: "float32";
    #: "bfloat16" (torch autocast: convolutions and matrix products in bfloat16,
    #: weights, optimiser, output layers and losses in float32), about twice as fast
    #: where the CPU has AMX tiles and slower where it has no bfloat16 instructions;
    #: or "auto": bfloat16 where the CPU has AMX, else float32 (the run's metrics.csv
    #: and policy files record which ran).
    precision: str = field(default="auto", metadata=allowed(choices=PRECISIONS))
    #: Torch device of the network, its optimiser and the rollout storage: "cpu" or
    #: "cuda" (an NVIDIA GPU; MAPPO only). Independent of world.backend, which says
    #: where the simulator runs (piloc.train.device).
    device: str = field(default="cpu", metadata=allowed(choices=DEVICES))

    # ------------------------------------------------------------ validation (piloc.train.validation)
    #: Validate every this many updates (and after the last); 0 turns validation off.
    validate_every: int = field(default=40, metadata=allowed(0))
    #: Scenarios per validation, drawn from the train split (never the test split).
    validation_scenarios: int = field(default=128, metadata=allowed(1))
    #: Seed of the validation scenario draw (the same scenarios at every validation).
    validation_seed: int = field(default=1000, metadata=allowed(0))
    #: torch intra-op threads (the simulator's Taichi threads are set at its start).
    torch_threads: int = field(default=2, metadata=allowed(1))
    #: Write a checkpoint every this many updates (and always after the last one).
    checkpoint_every: int = field(default=10, metadata=allowed(1))
    #: Write a metrics.csv row and TensorBoard scalars every this many updates.
    log_every: int = field(default=1, metadata=allowed(1))
    #: Show a tqdm progress bar.
    progress: bool = True

    def validate(self) -> "TrainConfig":
        """Raise :class:`~piloc.validation.ConfigError` naming the first key outside its allowed range."""
        check_fields(self, "train")
        batch = self.num_envs * self.rollout_length
        if self.minibatches > batch:
            raise ConfigError(
                f"train.minibatches={self.minibatches} is more than the {batch} environment steps of a rollout "
                "(num_envs * rollout_length)"
            )
        if self.curriculum_start > self.curriculum_max:
            raise ConfigError(
                f"train.curriculum_start={self.curriculum_start} is above train.curriculum_max={self.curriculum_max}"
            )
        if self.algo != "mappo" and self.device != "cpu":
            raise ConfigError(f"train.device={self.device} is for algo=mappo; algo={self.algo} keeps its networks "
                              "and replay buffer on the CPU in this version (use train.device=cpu)")
        if self.algo != "mappo" and self.failure_replay:
            raise ConfigError(f"train.failure_replay={self.failure_replay} is for algo=mappo; algo={self.algo} "
                              "draws its episodes uniformly (set train.failure_replay=0)")
        if self.algo != "mappo" and (self.init_from or self.trainable != "all"):
            raise ConfigError(f"train.init_from and train.trainable are for algo=mappo; algo={self.algo} starts "
                              "fresh and trains everything (set train.init_from='' and train.trainable=all)")
        if self.trainable == "late-head" and not (self.network.model == "egocentric"
                                                   and self.network.egocentric.plan_hint_late_head):
            raise ConfigError("train.trainable=late-head trains only the late head, but the network has none: "
                              "use a model with train.network.egocentric.plan_hint_late_head=true "
                              "(model=egocentric-lean-frontier-head or egocentric-lean-goal-head)")
        if self.trainable == "late-head" and not self.init_from:
            raise ConfigError("train.trainable=late-head freezes every weight but the late head's, so it needs "
                              "train.init_from=FILE to freeze a trained play (a default-model policy file); "
                              "without it the early play would stay as initialised")
        if self.algo != "mappo" and self.imitation_weight:
            raise ConfigError(f"train.imitation_weight={self.imitation_weight} is for algo=mappo; algo={self.algo} "
                              "has no imitation term (set train.imitation_weight=0)")
        if self.imitation_from_update and not self.imitation_weight:
            raise ConfigError(f"train.imitation_from_update={self.imitation_from_update} starts an imitation term, "
                              "but train.imitation_weight is 0 (set a weight above 0, or imitation_from_update=0)")
        if self.imitation_replaces_ppo and not self.imitation_weight:
            raise ConfigError("train.imitation_replaces_ppo=true leaves the imitated samples out of PPO's loss, but "
                              "train.imitation_weight is 0, so none is imitated (set a weight above 0)")
        if self.imitation_teaches == "hint-weight":
            ego = self.network.egocentric
            if not self.imitation_weight:
                raise ConfigError("train.imitation_teaches=hint-weight names what an imitation term trains, but "
                                  "train.imitation_weight is 0 (set a weight above 0, or imitation_teaches=policy)")
            if self.network.model != "egocentric" or not (ego.plan_hint_flag and ego.plan_hint_bias):
                raise ConfigError("train.imitation_teaches=hint-weight trains the learned weight of the planner's "
                                  "hint, which only model=egocentric with plan_hint_flag=true and plan_hint_bias "
                                  "above 0 has (for example model=egocentric-lean-goal-fresh); got "
                                  f"model={self.network.model}, plan_hint_flag={ego.plan_hint_flag}, "
                                  f"plan_hint_bias={ego.plan_hint_bias}")
        if self.algo != "mappo" and self.precision == "bfloat16":
            raise ConfigError(f"train.precision=bfloat16 is for algo=mappo; algo={self.algo} trains in float32 "
                              "(use precision auto or float32)")
        self.network.validate()
        self.offpolicy.validate()
        self.qmix.validate()
        self.masac.validate()
        return self

    @property
    def steps_per_update(self) -> int:
        """Environment steps in one rollout."""
        return self.num_envs * self.rollout_length

    @property
    def total_updates(self) -> int:
        """Updates needed to reach total_env_steps."""
        return -(-self.total_env_steps // self.steps_per_update)
