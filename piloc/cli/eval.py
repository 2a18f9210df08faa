"""``piloc eval`` (SPEC's evaluation protocol) and ``piloc render`` (a GIF of one evaluation episode)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from piloc.eval.policies import POLICIES


def split_positionals(values: list[str], default: str = "piloc") -> tuple[str, list[str]]:
    """``[EXPERIMENT] [key=value ...]`` -> (experiment, overrides)."""
    values = list(values or [])
    experiment = default
    if values and "=" not in values[0]:
        experiment = values.pop(0)
    stray = [value for value in values if "=" not in value]
    if stray:
        raise ValueError(f"{stray[0]!r} is neither the experiment (which comes first) nor a key=value override")
    return experiment, values


def _policy_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", nargs="*", metavar="[EXPERIMENT] [key=value]",
                        help="experiment config name or YAML (default: piloc), then overrides such as "
                             "comm=lossy or eval.confidence=0.9")
    parser.add_argument("--policy", choices=sorted(POLICIES), default="frontier",
                        help="what acts (default: frontier)")
    parser.add_argument("--checkpoint", metavar="PATH", help="trained policy file for --policy checkpoint")
    parser.add_argument("--fallback", help="fallback planner: none, hybrid, late-frontier or an installed one, as fallback=NAME "
                                             "(default: the experiment's, normally none)")
    parser.add_argument("--seed", type=int, help="scenario draw seed (default: eval.seed, 0)")
    parser.add_argument("--max-steps", type=int, help="episode step limit (default: eval.max_steps, 250)")
    parser.add_argument("--agents", type=int, help="agents per scenario (default: eval.n_agents, 2)")


#: The flags of ``piloc eval`` and ``piloc render`` that also set an eval value.
EVAL_FLAGS = {"n_agents": "--agents N", "max_steps": "--max-steps N"}


def reject_protocol_overrides(dotted: list[str]) -> None:
    """Refuse ``world.*`` overrides that the protocol's ``eval.*`` values would silently replace."""
    from piloc.eval.config import REPLACED_WORLD_SETTINGS, refuse_replaced_overrides

    reasons = {}
    for key, eval_key in REPLACED_WORLD_SETTINGS.items():
        instead = f"eval.{eval_key}=N" + (f" or {EVAL_FLAGS[eval_key]}" if eval_key in EVAL_FLAGS else "")
        reasons[key] = (f"an evaluation plays the protocol's eval.{eval_key}, which replaces {key}; "
                        f"give {instead} instead")
    refuse_replaced_overrides(dotted, reasons)


def _load(args, **overrides):
    from piloc.config import load_config
    from piloc.eval.config import eval_config
    from piloc.eval.policies import make_policy

    experiment, dotted = split_positionals(args.config)
    reject_protocol_overrides(dotted)
    config = load_config(experiment, dotted)
    eval_cfg = eval_config(config, fallback=args.fallback, seed=args.seed, max_steps=args.max_steps,
                           n_agents=args.agents, **overrides)
    if args.checkpoint and args.policy != "checkpoint":
        raise ValueError(f"--checkpoint is only used with --policy checkpoint, not --policy {args.policy}")
    policy = make_policy(args.policy, args.checkpoint, seed=eval_cfg.seed, deterministic=eval_cfg.deterministic,
                         device=eval_cfg.device)
    return config, eval_cfg, policy


def _eval(args: argparse.Namespace) -> int:
    from piloc.eval.runner import evaluate

    config, eval_cfg, policy = _load(args, scenarios=args.scenarios, batch_size=args.batch_size)

    def progress(done: int, total: int) -> None:
        if total > eval_cfg.batch:
            print(f"  {done}/{total} scenarios", file=sys.stderr)

    result = evaluate(config, policy, eval_cfg, progress=progress)
    print(result.table())
    out = Path(args.out)
    json_path, csv_path = result.to_json(out / "results.json"), result.to_csv(out / "episodes.csv")
    print(f"wrote {json_path} and {csv_path}")
    return 0


def record_scenario(config, policy, eval_cfg, scenario: int, scale: int = 6):
    """Play scenario ``scenario`` of ``eval_cfg``'s draw alone, drawing every step.

    The episode is the one :func:`piloc.eval.runner.evaluate` plays for that
    scenario (same map, env seed and settings).

    Returns:
        ``(frames, summary)``: uint8 [H, W, 3] frames (after reset, then one
        per step) and a dict with map_id, map_name, env_seed, steps,
        targets_found, success and fallback_steps.
    """
    import torch

    from piloc.env.build import load_maps, make_env
    from piloc.eval.config import draw_scenarios
    from piloc.eval.policies import env_options
    from piloc.eval.runner import evaluation_config
    from piloc.pictures.annotate import annotated_frame

    config = evaluation_config(config, eval_cfg)
    map_set = load_maps(config, "eval")
    env = make_env(config, 1, split="eval", autoreset=False, maps=map_set,
                   threads=eval_cfg.threads, **env_options(policy))
    map_ids, env_seeds = draw_scenarios(eval_cfg.seed, scenario + 1, env.sim.n_maps)
    map_id, env_seed = int(map_ids[-1]), int(env_seeds[-1])
    observation = env.reset(seed=[env_seed], map_ids=[map_id])
    policy.reset(env, torch.ones(1, dtype=torch.uint8))
    name = getattr(policy, "name", None)
    frames = [annotated_frame(env, 0, scale, policy=name)]
    fallback_steps = 0
    while True:
        observation, _, terminated, truncated, info = env.step(policy.act(observation, env))
        fallback_steps += int(info["fallback"].sum()) if "fallback" in info else 0
        driven = info["fallback"][0].cpu().numpy() if "fallback" in info else None
        frames.append(annotated_frame(env, 0, scale, policy=name, fallback=driven))
        if bool(terminated[0] | truncated[0]):
            break
    found = int(env.sim.targets_found[0])
    names = getattr(map_set, "names", None)
    summary = {
        "map_id": map_id, "map_name": str(names[map_id]) if names else str(map_id), "env_seed": env_seed,
        "steps": len(frames) - 1, "targets_found": found, "success": found == eval_cfg.n_targets,
        "fallback_steps": fallback_steps,
    }
    return frames, summary


def _render(args: argparse.Namespace) -> int:
    from piloc.pictures.render import check_output_options, save_gif, save_png

    out = Path(args.out)
    check_output_options(out, args.scale, args.fps)
    if args.scenario < 0:
        raise ValueError(f"--scenario {args.scenario} is not allowed; give an index >= 0")
    config, eval_cfg, policy = _load(args)
    frames, summary = record_scenario(config, policy, eval_cfg, args.scenario, args.scale)
    path = save_gif(frames, out, fps=args.fps) if out.suffix.lower() == ".gif" else save_png(frames[-1], out)
    height, width = frames[-1].shape[:2]
    outcome = "success" if summary["success"] else "failure"
    print(f"wrote {path} ({len(frames)} frames, {width}x{height} px): scenario {args.scenario} of seed "
          f"{eval_cfg.seed}, map {summary['map_name']}, env seed {summary['env_seed']}, {policy.name}, "
          f"{outcome} after {summary['steps']} steps, {summary['targets_found']}/{eval_cfg.n_targets} targets, "
          f"fallback drove {summary['fallback_steps']} agent-steps")
    return 0


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    """Add ``piloc eval`` and ``piloc render`` to the top-level ``subparsers``."""
    evaluate = subparsers.add_parser(
        "eval", help="evaluate a policy with the paper's protocol (SR, AS, SV, ANTO with 95%% intervals)",
        description="Play the evaluation protocol (250 test scenarios from a fixed seed) and print the metrics. "
                    "eval.* settings (n_agents, n_targets, max_steps, split) replace the world's.",
    )
    _policy_arguments(evaluate)
    evaluate.add_argument("--scenarios", type=int, help="number of scenarios (default: eval.scenarios, 250)")
    evaluate.add_argument("--batch-size", type=int, help="environments stepped together (default: all scenarios)")
    evaluate.add_argument("--out", default="results/eval", metavar="DIR",
                          help="folder for results.json and episodes.csv (default: results/eval)")
    evaluate.set_defaults(handler=_eval)

    render = subparsers.add_parser(
        "render", help="write a GIF of one evaluation episode (map, pheromone, agents' knowledge, targets)",
        description="Play one scenario of the evaluation protocol and record every step as a frame.",
    )
    _policy_arguments(render)
    render.add_argument("--scenario", type=int, default=0, help="scenario index of the draw (default: 0)")
    render.add_argument("--scale", type=int, default=6, help="pixels per cell (default: 6)")
    render.add_argument("--fps", type=float, default=10.0, help="GIF frames per second (default: 10)")
    render.add_argument("--out", default="episode.gif", metavar="PATH",
                        help="a .gif for the episode or a .png for its last frame (default: episode.gif)")
    render.set_defaults(handler=_render)
