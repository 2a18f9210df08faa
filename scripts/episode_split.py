"""Where an evaluation's steps go: episodes solved early, and how long the others last.

Reads the ``episodes.csv`` files that ``piloc experiment comparison`` (or
``ablation``, ``scalability``) writes under ``OUT/runs/NAME-sK/`` and prints,
for every run name and over the evaluation seeds asked for: failures, SR,
AS, the share of episodes solved before step ``--step`` and the mean length
of the episodes that reach it. The split tells a policy that is slow in its
opening from one that is slow in its late search, which AS alone mixes.

    python scripts/episode_split.py /tmp/cmp --seeds 0 1 2 3 --step 75
    python scripts/episode_split.py /tmp/cmp --names piloc-t1 frontier

docs/how-to/train.md (the imitation sections) reports what it found.
"""

import argparse
import csv
import pathlib
from dataclasses import dataclass


@dataclass(frozen=True)
class Split:
    """One run name's episodes, pooled over its seeds."""

    name: str
    episodes: int
    failures: int
    average_steps: float
    #: Share of the episodes solved before the split step.
    solved_before: float
    #: Mean length of the episodes that reach the split step (solved or not); NaN when none does.
    length_past: float

    @property
    def success_rate(self) -> float:
        return 1.0 - self.failures / self.episodes


def episode_files(out: pathlib.Path) -> dict[str, dict[int, pathlib.Path]]:
    """``{run name: {evaluation seed: episodes.csv}}`` of a comparison's output folder."""
    runs = out / "runs"
    if not runs.is_dir():
        raise FileNotFoundError(f"{out} has no runs/ folder; give the --out folder of a piloc experiment command")
    found: dict[str, dict[int, pathlib.Path]] = {}
    for folder in sorted(runs.iterdir()):
        name, _, seed = folder.name.rpartition("-s")
        path = folder / "episodes.csv"
        if name and seed.isdigit() and path.is_file():
            found.setdefault(name, {})[int(seed)] = path
    return found


def split(name: str, paths: list[pathlib.Path], step: int) -> Split:
    """The :class:`Split` of the episodes in ``paths`` at episode step ``step``."""
    rows = [row for path in paths for row in csv.DictReader(path.open())]
    if not rows:
        raise ValueError(f"{name}: no episodes in {[str(p) for p in paths]}")
    lengths = [int(row["steps"]) for row in rows]
    solved = [row["success"] == "1" for row in rows]
    past = [length for length in lengths if length >= step]
    return Split(
        name=name, episodes=len(rows), failures=solved.count(False),
        average_steps=sum(lengths) / len(rows),
        solved_before=sum(1 for length, ok in zip(lengths, solved) if ok and length < step) / len(rows),
        length_past=sum(past) / len(past) if past else float("nan"),
    )


def main(argv: list[str] | None = None) -> list[Split]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", type=pathlib.Path, help="the --out folder of a piloc experiment command")
    parser.add_argument("--seeds", type=int, nargs="+", help="evaluation seeds to pool (default: every one found)")
    parser.add_argument("--step", type=int, default=75, help="the episode step to split at (default 75)")
    parser.add_argument("--names", nargs="+", help="run names to show (default: all), as in runs/NAME-sK")
    args = parser.parse_args(argv)
    if args.step < 1:
        parser.error(f"--step must be at least 1, got {args.step}")
    found = episode_files(args.out)
    names = args.names or sorted(found)
    unknown = [name for name in names if name not in found]
    if unknown:
        parser.error(f"no runs named {unknown} under {args.out / 'runs'}; there are {sorted(found)}")
    splits = []
    print(f"| run | episodes | failures | SR | AS | solved before step {args.step} | mean length of those reaching it |")
    print("|---|---|---|---|---|---|---|")
    for name in names:
        seeds = sorted(found[name]) if args.seeds is None else args.seeds
        missing = [seed for seed in seeds if seed not in found[name]]
        if missing:
            parser.error(f"{name} has no evaluation seeds {missing}; it has {sorted(found[name])}")
        result = split(name, [found[name][seed] for seed in seeds], args.step)
        splits.append(result)
        print(f"| {name} | {result.episodes} | {result.failures} | {100 * result.success_rate:.2f}% | "
              f"{result.average_steps:.2f} | {100 * result.solved_before:.1f}% | {result.length_past:.1f} |")
    return splits


if __name__ == "__main__":
    main()
