"""The simulator benchmark: a real (tiny) measurement and how repeated runs combine."""

from piloc.bench.sim_bench import combine_runs, format_table, measure_one


def test_one_measurement_reports_step_floor_and_memory():
    row = measure_one(batch=2, agents=2, steps=3, warmup=1, reference_envs=1, extra=None)
    assert row["batch"] == 2 and row["variant"] == "bare"
    assert row["step_ms"] > 0 and row["floor_ms"] > 0 and row["peak_rss_mb"] > 0
    assert abs(row["agent_steps_per_s"] - 2 * 2 / (row["step_ms"] / 1e3)) < 1e-6 * row["agent_steps_per_s"]
    assert abs(row["step_over_floor"] - row["step_ms"] / row["floor_ms"]) < 1e-9 * row["step_over_floor"]
    # The Taichi step is the kernels' share of env.step, which also does the env's bookkeeping.
    assert 0 < row["step_ms"] < row["env_step_ms"]
    assert abs(row["env_step_over_floor"] - row["env_step_ms"] / row["floor_ms"]) < 1e-9 * row["env_step_over_floor"]
    # grid + pheromone window + state bytes of 2 environments with 2 agents on 60x60 maps
    assert row["floor_mb"] == (2 * 2 * 3 * 3600 + 2 * 2 * 11 * 11 * 4 + 2 * 4 * 3600) / 1e6


def test_repeated_runs_keep_the_median_run_whole_and_list_every_ratio():
    def run(ratio, rss):
        return {"batch": 4, "agents": 2, "variant": "bare", "step_ms": ratio, "agent_steps_per_s": 8 / ratio,
                "reference_envs": 1, "reference_agent_steps_per_s": 1.0, "floor_ms": 1.0, "floor_mb": 1.0,
                "step_over_floor": ratio, "taichi_over_reference": 1.0, "peak_rss_mb": rss,
                "env_step_ms": ratio + 1, "env_agent_steps_per_s": 8 / (ratio + 1), "env_step_over_floor": ratio + 1}

    row = combine_runs([run(4.0, 10), run(3.0, 30), run(5.0, 20)])
    assert row["step_over_floor"] == 4.0 and row["step_ms"] == 4.0  # the middle run, whole
    assert row["step_over_floor_runs"] == [4.0, 3.0, 5.0]
    assert row["peak_rss_mb"] == 30
    even = combine_runs([run(3.0, 1), run(5.0, 1)])
    assert even["step_over_floor"] == 5.0, "an even count takes the upper middle, never the flattering one"
    assert "| 4.0x (4.0, 3.0, 5.0) | 5.0x |" in format_table([row])
