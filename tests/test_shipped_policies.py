"""Every shipped policy loads, comes with its run's record, and is the model its record says."""

import dataclasses

import pytest
import torch
from omegaconf import OmegaConf

from piloc.studies import shipped
from piloc.studies.common import POLICY_DIR
from piloc.train.config import NetworkConfig
from piloc.train.policy import load_model

#: One file for every row of the paper's tables 1, figure 6 and figure 7, and the ablation's full model's
#: further seeds (table 1's PILOC seeds 2 and 3, piloc-seed2 and -seed3, are pooled when shipped).
REQUIRED = ["piloc", "piloc-paper", "ippo", "masac", "qmix", "piloc-ablation", "piloc-ablation-seed2",
            "piloc-ablation-seed3", "piloc-ph", "piloc-com", "piloc-com-ph", "piloc-3agents", "piloc-4agents",
            "piloc-5agents"]
#: Every policy file in the folder: the tables' files and any other shipped beside them.
SHIPPED = sorted(path.stem for path in POLICY_DIR.glob("*.pt"))


def test_every_row_of_the_papers_tables_has_a_shipped_policy():
    missing = [stem for stem in REQUIRED if stem not in SHIPPED]
    assert not missing, f"not shipped: {missing}"


@pytest.mark.parametrize("stem", SHIPPED)
def test_a_shipped_policy_comes_with_its_config_metrics_and_curve(stem):
    for suffix in (".yaml", "-metrics.csv", "-training-curve.png"):
        assert (POLICY_DIR / f"{stem}{suffix}").is_file(), f"{stem}{suffix}"
    header = (POLICY_DIR / f"{stem}-metrics.csv").read_text().splitlines()[0].split(",")
    assert "val_success_rate" in header and "agent_steps" in header


@pytest.mark.parametrize("stem", SHIPPED)
def test_a_shipped_policy_is_the_model_its_recorded_config_names(stem):
    model = load_model(POLICY_DIR / f"{stem}.pt")
    saved = torch.load(POLICY_DIR / f"{stem}.pt", weights_only=True)
    assert saved["parts"] == ["actor"], "shipped policies keep the actor only"
    recorded = OmegaConf.load(POLICY_DIR / f"{stem}.yaml")
    network = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(NetworkConfig), recorded.train.network))
    assert dataclasses.asdict(model.cfg) == dataclasses.asdict(network)
    with_pheromone = bool(recorded.world.pheromone_observation)
    assert (model.window is not None) == with_pheromone
    assert saved["network"]["window"] == (recorded.world.pheromone_window or 11 if with_pheromone else None)


def _budget(stem: str) -> int:
    """The agent-steps a shipped policy's run was set to train for: whole updates until train.total_env_steps
    is reached (TrainConfig.total_updates rounds up), times the agents."""
    recorded = OmegaConf.load(POLICY_DIR / f"{stem}.yaml")
    per_update = recorded.train.num_envs * recorded.train.rollout_length
    updates = -(-recorded.train.total_env_steps // per_update)
    return updates * per_update * recorded.world.n_agents


def test_a_shipped_policy_knows_how_long_it_was_trained():
    for stem in SHIPPED:
        record = shipped.training_record(POLICY_DIR / f"{stem}.pt")
        assert record is not None and record["agent_steps"] > 0 and record["minutes"] > 0, stem
        assert record["agent_steps"] <= _budget(stem), stem
    assert shipped.describe_training([POLICY_DIR / "piloc.pt"]).endswith(" min")


def test_a_second_stage_says_which_file_it_started_from():
    # Its own run's minutes leave out the first stage's, so the table cell names the first stage.
    assert shipped.first_stage(POLICY_DIR / "piloc-plus-late-head.pt") == "piloc/policies/piloc.pt"
    assert shipped.describe_training([POLICY_DIR / "piloc-plus-late-head.pt"]).endswith(" min after piloc.pt")
    assert shipped.first_stage(POLICY_DIR / "piloc.pt") == ""


def test_the_ablation_and_scalability_policies_were_trained_in_their_own_worlds():
    for variant, stems in shipped.ABLATION.items():
        for stem in stems:
            if stem in SHIPPED:
                assert OmegaConf.load(POLICY_DIR / f"{stem}.yaml").name == variant, stem
    for agents, stem in shipped.SCALABILITY.items():
        if stem in SHIPPED:
            assert OmegaConf.load(POLICY_DIR / f"{stem}.yaml").world.n_agents == agents, stem
    budgets = {stem: _budget(stem) for stems in shipped.ABLATION.values() for stem in stems if stem in SHIPPED}
    assert len(set(budgets.values())) <= 1, f"the ablation's variants have different training budgets: {budgets}"
    seeds = [OmegaConf.load(POLICY_DIR / f"{stem}.yaml").train.seed for stem in shipped.COMPARISON["PILOC"]
             if stem in SHIPPED]
    assert len(set(seeds)) == len(seeds), "each PILOC file is its own training seed"
    if "piloc-paper" in SHIPPED:
        recorded = OmegaConf.load(POLICY_DIR / "piloc-paper.yaml").train.network
        assert recorded.model == "paper" and not recorded.action_mask
    if "ippo" in SHIPPED:
        assert OmegaConf.load(POLICY_DIR / "ippo.yaml").train.network.critic_input == "local"
