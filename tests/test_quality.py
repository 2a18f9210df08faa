"""``piloc bench quality``: time to quality from a real run's validation rows, beside Frontier on the same scenarios."""

import csv

from omegaconf import OmegaConf

from piloc.cli import main
from piloc.config import group_choices, load_config, train_config
from piloc.train.quality import best_validation, first_reaching, model_label


def test_first_reaching_and_best_validation_read_the_validation_rows_only():
    nan = float("nan")
    metrics = {"wall_time": [60.0, 120.0, 180.0, 240.0], "agent_steps": [10, 20, 30, 40],
               "val_success_rate": [nan, 0.9, 0.96, 0.96], "val_average_steps": [nan, 120.0, 100.0, 90.0]}
    assert first_reaching(metrics, 0.90) == (2.0, 20)
    assert first_reaching(metrics, 0.95) == (3.0, 30)
    assert first_reaching(metrics, 0.99) is None
    assert best_validation(metrics) == (0.96, 90.0, 4.0), "ties in SR go to the lower AS"


def test_bench_quality_tabulates_a_trained_run_and_names_its_model(tmp_path, capsys):
    run = tmp_path / "hint-run"
    assert main(["train", "piloc", "model=egocentric-hint", "train=tiny", "train.validate_every=4",
                 "train.validation_scenarios=4", "--run-dir", str(run)]) == 0
    capsys.readouterr()
    assert main(["bench", "quality", str(run)]) == 0
    table = capsys.readouterr().out.strip().splitlines()
    assert table[0].startswith("| run | model | val SR >= 90% |") and len(table) == 3
    cells = [cell.strip() for cell in table[2].strip("|").split("|")]
    assert cells[:2] == ["hint-run", "egocentric-hint"]
    with open(run / "metrics.csv") as handle:
        rows = list(csv.DictReader(handle))
    validations = [float(row["val_success_rate"]) for row in rows if row["val_success_rate"]]
    assert len(validations) == 4, "train=tiny runs 16 updates: a validation every 4"
    assert cells[5].startswith(f"{100 * max(validations):.1f}% / ")
    assert cells[4].split(":")[0].endswith("%"), "Frontier's SR on the same validation scenarios"
    assert cells[6].endswith(f"{int(rows[-1]['agent_steps']) / 1e6:.2f} M")
    # A shipped policy file reads the metrics and config shipped beside it: the same row, under its name.
    assert main(["ship-policy", str(run), "--name", "hint", "--out", str(tmp_path / "shipped")]) == 0
    capsys.readouterr()
    assert main(["bench", "quality", str(tmp_path / "shipped" / "hint.pt")]) == 0
    shipped = [cell.strip() for cell in capsys.readouterr().out.strip().splitlines()[2].strip("|").split("|")]
    assert shipped == ["hint", *cells[1:]]



def test_the_model_label_names_each_model_config():
    names = group_choices("model")
    assert {"paper", "egocentric", "egocentric-hint", "egocentric-hint-bias", "egocentric-frontier-hint-bias",
            "egocentric-lean"} <= set(names)
    for name in names:
        network = OmegaConf.structured(train_config(load_config("piloc", [f"model={name}"])).network)
        assert model_label(network) == name
        # IPPO's local critic does not change the model's name.
        ippo = OmegaConf.structured(train_config(load_config("ippo", [f"model={name}"])).network)
        assert ippo.critic_input == "local" and model_label(ippo) == name
    network = OmegaConf.create({"model": "egocentric", "egocentric": {"frontier_channel": True}})
    assert model_label(network) == "egocentric + frontier channel"
    # The lean model's traits with the default widths: named by its traits, not as the lean model.
    wide = OmegaConf.structured(train_config(load_config("piloc", ["model=egocentric-lean",
                                                                   "train.network.egocentric.features=256"])).network)
    assert model_label(wide) == "egocentric-frontier-hint-bias + other settings"
