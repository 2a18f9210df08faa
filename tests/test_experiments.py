"""The experiment commands end to end on a tiny budget, and the grid runner's backends."""

import argparse
import json
import re
import sys

import pytest
from PIL import Image

from piloc.studies.grid import RAY_MISSING, EvalJob, run_grid

TINY = ["--quick", "--scenarios", "3", "--max-steps", "12"]


def piloc(*argv):
    """Run ``piloc experiment ...`` through the experiment commands' own parser."""
    from piloc.cli import experiment as cli

    top = argparse.ArgumentParser(prog="piloc")
    cli.add_commands(top.add_subparsers(dest="command"))
    args = top.parse_args(["experiment", *argv])
    return args.handler(args)


def check_pngs(folder, *names):
    for name in names:
        with Image.open(folder / name) as image:
            assert image.format == "PNG" and image.size[0] > 100


def test_comparison_on_the_process_pool_writes_table_plots_and_runs(tmp_path):
    out = tmp_path / "comparison"
    assert piloc("comparison", *TINY, "--no-shipped", "--seeds", "2", "--workers", "2", "--out", str(out)) == 0
    text = (out / "results.md").read_text()
    assert "| Frontier |" in text and "| random |" in text and "| omniscient (reference) |" in text
    assert "18.4%" in text and "225.14" in text, "the paper's Frontier row beside ours"
    assert "seeds [0, 1]" in text
    check_pngs(out, "comparison.png")
    data = json.loads((out / "results.json").read_text())
    frontier = data["rows"][0]
    assert frontier["labels"] == {"method": "Frontier"} and frontier["episodes"] == 6
    assert [run["seed"] for run in frontier["per_seed"]] == [0, 1]
    assert (out / "runs" / "frontier-s1" / "episodes.csv").is_file()


def test_comparison_runs_learned_methods_with_and_without_the_hybrid_and_pools_training_seeds(tmp_path):
    from piloc.studies.common import POLICY_DIR

    shipped_policy = str(POLICY_DIR / "piloc.pt")
    methods = tmp_path / "methods.yaml"
    methods.write_text(f"methods:\n  - name: IPPO\n    checkpoint: {shipped_policy}\n")
    out = tmp_path / "comparison"
    # The same file twice under one name stands for two training seeds of one method.
    assert piloc("comparison", *TINY, "--no-shipped", "--backend", "serial", "--greedy",
                 "--checkpoint", f"PILOC={shipped_policy}", "--checkpoint", f"PILOC={shipped_policy}",
                 "--methods", str(methods), "--out", str(out)) == 0
    text = (out / "results.md").read_text()
    for row in ("| PILOC |", "| PILOC + hybrid |", "| PILOC, greedy |", "| PILOC + hybrid, greedy |", "| IPPO |",
                "| IPPO + hybrid |", "| Frontier |"):
        assert row in text
    assert "95.6%" in text and "87.2%" in text
    assert "## Each training seed" in text
    data = json.loads((out / "results.json").read_text())
    pooled = next(row for row in data["rows"] if row["labels"] == {"method": "PILOC"})
    assert pooled["episodes"] == 6 and len(pooled["training_seeds"]) == 2
    # Identical files: both "seeds" played the same episodes.
    first, second = (seed["metrics"]["SR"]["value"] for seed in pooled["training_seeds"])
    assert first == second


def test_the_comparison_lists_the_shipped_methods_by_default(tmp_path):
    from piloc.studies.comparison import shipped_methods

    methods = {method.name: method for method in shipped_methods()}
    assert "PILOC" in methods and methods["PILOC"].checkpoints[0].endswith("piloc.pt")
    assert methods["PILOC"].fallbacks == ("none", "hybrid")


def test_comparison_plays_the_learned_methods_with_the_fallbacks_named(tmp_path):
    from piloc.studies.common import POLICY_DIR

    out = tmp_path / "comparison"
    assert piloc("comparison", *TINY, "--no-shipped", "--backend", "serial", "--checkpoint",
                 f"PILOC={POLICY_DIR / 'piloc.pt'}", "--fallback", "late-frontier", "--out", str(out),
                 "--paired-against", "PILOC + late-frontier", "fallback=late-frontier", "fallback.params.after=4") == 0
    rows = {row["labels"]["method"]: row for row in json.loads((out / "results.json").read_text())["rows"]}
    assert "PILOC + late-frontier" in rows and "Frontier" in rows
    # From step 4 of 12 on the planner drove the agents that still had a frontier.
    assert rows["PILOC + late-frontier"]["fallback_share"] > 0
    assert "PILOC" not in rows and "PILOC + hybrid" not in rows, "only the fallbacks named"
    with pytest.raises(Exception, match=r"fallback=late-fronteir.*did you mean 'late-frontier'"):
        piloc("comparison", *TINY, "--no-shipped", "--fallback", "late-fronteir", "--out", str(tmp_path / "x"))


def test_comparison_rejects_a_missing_checkpoint(tmp_path):
    with pytest.raises(FileNotFoundError, match="PILOC"):
        piloc("comparison", *TINY, "--checkpoint", f"PILOC={tmp_path / 'nope.pt'}")


@pytest.mark.parametrize("experiment, override, instead", [
    ("comparison", "world.n_targets=3", "eval.n_targets=N"),
    ("comparison", "world.max_steps=99", "--max-steps N"),
    ("comparison", "eval.scenarios=9", "--scenarios N"),
    ("comparison", "eval.seed=4", "--first-seed S"),
    ("ablation", "eval.fallback=none", "cannot be changed"),
    ("scalability", "world.n_agents=3", "this experiment varies it itself"),
    ("scalability", "eval.n_agents=3", "cannot be changed"),
])
def test_an_experiment_refuses_an_override_its_runs_would_replace(tmp_path, experiment, override, instead):
    out = tmp_path / "out"
    with pytest.raises(ValueError, match=re.escape(instead)) as error:
        piloc(experiment, *TINY, "--checkpoint-dir", str(tmp_path), "--out", str(out), override)
    assert override in str(error.value) and "no effect" in str(error.value)
    assert not out.exists(), "refused before any run"


@pytest.mark.parametrize("override", ["world.comm_range=3", "comm=global"])
def test_the_comm_sweep_refuses_an_override_of_what_it_sweeps(tmp_path, override):
    with pytest.raises(ValueError, match=re.escape(f"sets {override.partition('=')[0]} for each of its runs")):
        piloc("comm-sweep", *TINY, "--out", str(tmp_path / "out"), override)
    assert not (tmp_path / "out").exists()


def test_an_experiment_keeps_an_eval_override_no_run_replaces(tmp_path):
    out = tmp_path / "comparison"
    assert piloc("comparison", *TINY, "--no-shipped", "--backend", "serial", "--out", str(out),
                 "eval.n_targets=2") == 0
    frontier = json.loads((out / "results.json").read_text())["rows"][0]
    assert frontier["labels"] == {"method": "Frontier"}
    assert frontier["metrics"]["ANTO"]["value"] <= 2.0, "two targets per scenario, as asked"


def test_ablation_says_not_trained_instead_of_inventing_numbers(tmp_path):
    out = tmp_path / "ablation"
    assert piloc("ablation", *TINY, "--workers", "1", "--checkpoint-dir", str(tmp_path), "--out", str(out)) == 0
    text = (out / "results.md").read_text()
    assert text.count("not trained") >= 8, "SR and AS of all four variants"
    for paper_sr in ("81.6%", "88.8%", "91.2%", "95.6%"):
        assert paper_sr in text
    check_pngs(out, "ablation.png")
    data = json.loads((out / "results.json").read_text())
    assert [row["variant"] for row in data["rows"]] == ["piloc-com-ph", "piloc-ph", "piloc-com", "piloc"]
    assert all(row["learned"] is None and row["frontier"]["episodes"] == 3 for row in data["rows"])


def test_scalability_runs_each_team_size(tmp_path, monkeypatch):
    from piloc.studies import scalability

    # Without a shipped policy in sight, only the Frontier reference runs.
    monkeypatch.setattr(scalability, "POLICY_DIR", tmp_path / "no-policies")
    out = tmp_path / "scalability"
    assert piloc("scalability", *TINY, "--agents", "2,3", "--workers", "1", "--out", str(out)) == 0
    data = json.loads((out / "results.json").read_text())
    assert [row["agents"] for row in data["rows"]] == [2, 3]
    runs = sorted(p.name for p in (out / "runs").iterdir())
    assert runs == ["agents2-frontier-s0", "agents3-frontier-s0"]
    three = json.loads((out / "runs" / "agents3-frontier-s0" / "results.json").read_text())
    assert three["eval"]["n_agents"] == 3 and three["config"]["world"]["n_agents"] == 3
    check_pngs(out, "scalability.png")
    assert "123.51" in (out / "results.md").read_text()


def test_scalability_evaluates_the_shipped_policy_at_each_team_size(tmp_path):
    from piloc.studies.common import POLICY_DIR

    assert (POLICY_DIR / "piloc.pt").is_file() and (POLICY_DIR / "piloc-3agents.pt").is_file()
    out = tmp_path / "scalability"
    assert piloc("scalability", *TINY, "--agents", "2,3", "--workers", "1", "--out", str(out)) == 0
    runs = sorted(p.name for p in (out / "runs").iterdir())
    # The 2-agent policy at both sizes, and the policy trained for 3 agents at 3.
    assert runs == ["agents2-frontier-s0", "agents2-learned-s0", "agents3-frontier-s0", "agents3-learned-s0",
                    "agents3-trained-s0"]
    text = (out / "results.md").read_text()
    assert "policy for N trained for" in text and " M steps" not in text and "M steps," in text


def test_comm_sweep_runs_without_a_checkpoint_and_counts_messages(tmp_path):
    out = tmp_path / "comm"
    assert piloc("comm-sweep", *TINY, "--ranges", "20,0", "--drops", "0,1", "--workers", "2",
                 "--out", str(out)) == 0
    check_pngs(out, "comm_range.png", "comm_drop.png")
    rows = {(r["labels"]["sweep"], r["labels"]["value"]): r
            for r in json.loads((out / "results.json").read_text())["rows"]}
    assert set(rows) == {("range", 20.0), ("range", 0.0), ("drop", 0.0), ("drop", 1.0),
                         ("reference", "none"), ("reference", "global")}
    assert rows[("drop", 1.0)]["metrics"]["messages"]["value"] == 0.0
    assert rows[("reference", "none")]["metrics"]["messages"]["value"] == 0.0
    assert rows[("reference", "global")]["metrics"]["messages"]["value"] > 0.0
    lossy = json.loads((out / "runs" / "drop1-s0" / "results.json").read_text())
    assert lossy["config"]["comm"]["name"] == "lossy"
    assert lossy["config"]["comm"]["params"]["drop_probability"] == 1.0


def test_ray_backend_explains_how_to_install_ray(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(RuntimeError) as error:
        run_grid([EvalJob(key="a", eval={"scenarios": 1, "max_steps": 1})], backend="ray")
    assert str(error.value) == RAY_MISSING
    assert 'pip install "piloc[ray]"' in RAY_MISSING


def test_experiment_command_with_ray_backend_fails_before_running(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(RuntimeError, match=r'piloc\[ray\]'):
        piloc("comm-sweep", *TINY, "--backend", "ray", "--out", str(tmp_path))


def test_grid_keys_must_be_unique():
    with pytest.raises(ValueError, match="unique"):
        run_grid([EvalJob(key="a"), EvalJob(key="a")], backend="serial")


def test_a_failing_job_is_named(tmp_path):
    with pytest.raises(RuntimeError, match="'broken'"):
        run_grid([EvalJob(key="broken", policy="checkpoint", checkpoint=str(tmp_path / "none.pt"))],
                 backend="process", workers=1, log=None)
