"""Training sweeps and evaluation grids on a real local Ray instance (2 CPUs), kills included.

Every trial here is a real ``piloc train`` on the shipped dungeon maps,
shortened to a few updates. The reference is the same sweep run one trial
after another (``--backend serial``): Ray, and Ray after a kill, must give
the same metrics and bit-identical policies.

CI installs the Ray extra and sets ``PILOC_REQUIRE_RAY=1``, so there these
tests fail rather than skip when Ray is missing.
"""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from piloc.studies import sweep as sweeps

if os.environ.get("PILOC_REQUIRE_RAY") != "1":
    pytest.importorskip("ray", reason="Ray is an optional extra (pip install \"piloc[ray]\"); CI installs it")

# 24 updates of 32 environment steps, a checkpoint after each: long enough for a kill to land mid-run.
TINY = ["train.num_envs=4", "train.rollout_length=8", "train.total_env_steps=768", "train.validate_every=0",
        "train.checkpoint_every=1", "train.torch_threads=1", "train.curriculum=false"]
# Every Ray run here is a child process: Taichi kernels crash in a process that has started Ray.
# Two ablation variants, named as piloc experiment ablation looks them up.
TRIALS = ["piloc-ph", "piloc-com"]
TIMING = ("wall_time", "agent_steps_per_s")


def piloc(*args, **popen):
    return subprocess.Popen([sys.executable, "-m", "piloc.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, **popen)


def sweep_args(out):
    return ["sweep", *TRIALS, "--name", "{experiment}", "--out", str(out), *TINY]


def finish(process, timeout=400):
    output, _ = process.communicate(timeout=timeout)
    assert process.returncode == 0, output
    return output


def results(folder):
    """Per trial: the metrics rows without wall-clock columns, and the policy's content digest."""
    found = {}
    for name in TRIALS:
        with open(folder / f"{name}-metrics.csv", newline="") as handle:
            rows = [{key: value for key, value in row.items()
                     if key not in TIMING and not key.startswith(("share_", "seconds_"))}
                    for row in csv.DictReader(handle)]
        digest = torch.load(folder / f"{name}.pt", weights_only=True)["piloc_file"]["sha256"]
        found[name] = (rows, digest)
    return found


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The sweep run one trial after another: the results every other run must match."""
    out = tmp_path_factory.mktemp("serial") / "sweep"
    output = finish(piloc(*sweep_args(out), "--backend", "serial"))
    assert "finished" in output
    return results(out)


def wait_for(condition, timeout=300, what=""):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def checkpoints(out):
    return [name for name in TRIALS if (sweeps.run_folder(out, name) / "checkpoint.pt").is_file()]


def test_ray_sweep_matches_serial_and_feeds_the_experiments(reference, tmp_path):
    out = tmp_path / "sweep"
    output = finish(piloc(*sweep_args(out), "--backend", "ray", "--workers", "2"))
    assert results(out) == reference
    summary = list(csv.DictReader(open(out / "summary.csv")))
    assert [(row["name"], row["status"], row["update"]) for row in summary] == [(n, "finished", "24") for n in TRIALS]
    assert "| piloc-com | piloc-com | `train.num_envs=4" in output
    # The sweep folder is a policies folder: the ablation evaluates its two variants and names the others untrained.
    ablation = finish(piloc("experiment", "ablation", "--checkpoint-dir", str(out), "--seeds", "1", "--scenarios", "2",
                            "--max-steps", "20", "--backend", "serial", "--out", str(tmp_path / "ablation")))
    assert "| not trained |" in ablation
    notes = (tmp_path / "ablation" / "results.md").read_text()
    assert "not trained (no checkpoint): piloc-com-ph, piloc;" in notes
    rows = {row["variant"]: row for row in json.loads((tmp_path / "ablation" / "results.json").read_text())["rows"]}
    assert rows["piloc-ph"]["learned"] is not None and rows["piloc-com"]["learned"] is not None
    assert rows["piloc-com-ph"]["learned"] is None


def test_killed_driver_resumes_to_the_uninterrupted_results(reference, tmp_path):
    out = tmp_path / "sweep"
    # One trial at a time, so that the kill finds one trial half done and one not started.
    driver = piloc(*sweep_args(out), "--backend", "ray", "--workers", "1", start_new_session=True)
    wait_for(lambda: checkpoints(out), what="the first checkpoint")
    os.killpg(driver.pid, signal.SIGKILL)  # the driver, its Ray instance and the trainer: the machine "lost power"
    driver.wait()
    # A trainer dies with its Ray worker, a moment after the driver: judge the folder once all are gone.
    wait_for(lambda: not trainers_of(out), timeout=60, what="the killed sweep's trainers to end")
    cut_short = [name for name in checkpoints(out) if not sweeps.trial_finished(out, name)]
    assert cut_short and not all(sweeps.trial_finished(out, name) for name in TRIALS)
    finish(piloc("sweep", "--out", str(out), "--resume", "--backend", "ray", "--workers", "1"))
    assert results(out) == reference
    # The trials the kill cut short continued from their checkpoints rather than starting over.
    assert all(resumed(out, name) for name in cut_short)


def test_a_trial_whose_worker_dies_is_restarted_from_its_checkpoint(reference, tmp_path):
    import psutil

    out = tmp_path / "sweep"
    driver = piloc(*sweep_args(out), "--backend", "ray", "--workers", "1", "--max-failures", "2",
                   start_new_session=True)
    try:
        wait_for(lambda: checkpoints(out), what="the first checkpoint")
        victim = checkpoints(out)[0]
        run_dir = str(sweeps.run_folder(out, victim))
        trainer = next(p for p in psutil.process_iter(["cmdline"])
                       if run_dir in (p.info["cmdline"] or []) and "train" in p.info["cmdline"])
        worker = trainer.parent()  # the Ray Tune trial's actor process
        worker.kill()
        psutil.wait_procs([trainer], timeout=30)  # the trainer dies with its worker (no orphan writing)
        assert not trainer.is_running()
        finish(driver)
    finally:
        if driver.poll() is None:
            os.killpg(driver.pid, signal.SIGKILL)
    assert results(out) == reference
    assert resumed(out, victim)


def trainers_of(out) -> list:
    """The live trainer processes of the sweep in ``out`` (their --run-dir lies under it)."""
    import psutil

    found = []
    for process in psutil.process_iter(["cmdline"]):
        try:
            if any(str(out) in part for part in (process.info["cmdline"] or [])) and process.is_running():
                found.append(process)
        except psutil.Error:  # ended while we looked
            continue
    return found


def resumed(out, name) -> bool:
    """Whether the trial ran twice: first from scratch, then with --resume."""
    commands = [line for line in (out / "runs" / f"{name}.log").read_text().splitlines() if line.startswith("$ piloc")]
    return len(commands) == 2 and "--resume" not in commands[0] and "--resume" in commands[1]


GRID = ("[EvalJob(key=f'frontier-s{seed}', policy='frontier', eval={'scenarios': 8, 'max_steps': 60, 'seed': seed}) "
        "for seed in range(3)]")


def test_ray_evaluation_grid_equals_the_process_pool():
    # Each backend in a process of its own: a process that started Ray must not run Taichi kernels
    # afterwards (they segfault there), so the test process never starts Ray itself.
    def grid_in_a_child(backend):
        code = ("import json; from piloc.studies.grid import EvalJob, run_grid; "
                f"results = run_grid({GRID}, {backend!r}, workers=2, log=None); "
                "print(json.dumps([[r.labels['key'], r.metrics['SR'].value, r.metrics['AS'].value] for r in results]))")
        result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
        assert result.returncode == 0, result.stdout + result.stderr
        return json.loads(result.stdout.strip().splitlines()[-1])

    on_ray, in_pool = grid_in_a_child("ray"), grid_in_a_child("process")
    assert [key for key, _, _ in on_ray] == [f"frontier-s{seed}" for seed in range(3)]
    assert on_ray == in_pool


def test_unreachable_cluster_is_one_clear_line(tmp_path):
    process = piloc(*sweep_args(tmp_path / "sweep"), "--backend", "ray", "--address", "127.0.0.1:1")
    output = finish_failing(process)
    assert "could not start or reach the Ray cluster at '127.0.0.1:1'" in output
    assert "ray start --head" in output


def finish_failing(process):
    output, _ = process.communicate(timeout=300)
    assert process.returncode == 2, output
    return output


def test_sweep_without_ray_says_how_to_install_it(tmp_path):
    code = ("import sys; sys.modules['ray'] = None; from piloc.cli import main; "
            f"sys.exit(main(['sweep', '--out', {str(tmp_path / 'sweep')!r}, 'train.total_env_steps=64']))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert 'pip install "piloc[ray]"' in result.stderr and "--backend serial" in result.stderr
    assert not (tmp_path / "sweep").exists()  # nothing written: the same command works once Ray is installed


def test_sweep_refuses_bad_input(tmp_path):
    with pytest.raises(ValueError, match="must look like KEY=VALUE1,VALUE2"):
        sweeps.grid_trials(["piloc"], ["world.n_agents"], None, [])
    with pytest.raises(ValueError, match="two trials are named 'same'"):
        sweeps.grid_trials(["piloc"], ["world.n_agents=2,3"], None, [], name_template="same")
    with pytest.raises(ValueError, match="not one of: experiment, seed, n_agents"):
        sweeps.grid_trials(["piloc"], ["world.n_agents=2,3"], None, [], name_template="{agents}")
    with pytest.raises(ValueError, match="trial piloc-n_agnts2: .*unknown key 'world.n_agnts'"):
        sweeps.check_trials(sweeps.grid_trials(["piloc"], ["world.n_agnts=2"], None, []))
    with pytest.raises(ValueError, match="--preset 'table9' is not known"):
        sweeps.preset_trials("table9", [])
    with pytest.raises(FileNotFoundError, match="--resume needs a sweep folder"):
        sweeps.Sweep.load(tmp_path)
    sweep = sweeps.Sweep(tmp_path, sweeps.grid_trials(["piloc"], [], [1], TINY))
    sweep.save()
    with pytest.raises(FileExistsError, match="continue that sweep with --resume"):
        sweeps.run_sweep(sweep, backend="serial")


def test_presets_name_the_files_the_experiments_read():
    from piloc.studies import shipped

    names = {trial.name for preset in sweeps.PRESETS for trial in sweeps.preset_trials(preset, [])}
    assert names == set(shipped.all_stems())
    for preset in sweeps.PRESETS:
        sweeps.check_trials(sweeps.preset_trials(preset, ["train.total_env_steps=64"]))


def test_grid_product_and_names():
    trials = sweeps.grid_trials(["piloc", "piloc-ph"], ["world.n_agents=2,3", "comm=component"], [1, 2], ["x.y=1"])
    assert len(trials) == 8
    assert trials[0] == sweeps.Trial("piloc-n_agents2-commcomponent-seed1", "piloc",
                                     ("world.n_agents=2", "comm=component", "train.seed=1", "x.y=1"))
    named = sweeps.grid_trials(["piloc"], ["world.n_agents=3,4"], None, [], name_template="piloc-{n_agents}agents")
    assert [t.name for t in named] == ["piloc-3agents", "piloc-4agents"]
    assert Path(sweeps.run_folder(Path("/s"), "a")) == Path("/s/runs/a")


def test_taichi_and_ray_are_never_in_one_process():
    from piloc.sim.backend import start_taichi
    from piloc.studies import ray_cluster

    start_taichi("cpu")  # this test process runs kernels
    with pytest.raises(RuntimeError, match="cannot join Ray from this process, which already runs Taichi kernels"):
        ray_cluster.connect()
    code = ("import ray; ray.init(num_cpus=1, include_dashboard=False); "
            "from piloc.sim.backend import start_taichi; start_taichi('cpu')")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode != 0
    assert "cannot start Taichi here: Taichi kernels crash (segmentation fault) in a process that has started" \
        in result.stderr


def test_presets_train_for_the_budgets_the_shipped_files_record():
    import yaml
    from omegaconf import OmegaConf

    from piloc.studies.common import POLICY_DIR

    # override key -> where the shipped file's resolved config records it (a model group sets train.network.model)
    recorded_at = {key: key for key in ("train.total_env_steps", "train.time_limit_minutes", "train.seed",
                                        "train.torch_threads", "world.n_agents")}
    recorded_at["model"] = "train.network.model"
    for preset in sweeps.PRESETS:
        for trial in sweeps.preset_trials(preset, []):
            recorded = OmegaConf.load(POLICY_DIR / f"{trial.name}.yaml")
            for override in trial.overrides:
                key, _, value = override.partition("=")
                if key in recorded_at:
                    assert OmegaConf.select(recorded, recorded_at[key]) == yaml.safe_load(value), (trial.name, override)
