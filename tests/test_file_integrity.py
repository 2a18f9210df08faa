"""Files that cannot lie: a corruption script damages a real checkpoint, policy and map archive in each
way a disk, a copy or a user can, and asserts the one-line error each gets.

Each case names the file, says what is wrong and what to do; none ends in a
dependency's traceback, none trains on damaged weights, and none unpickles code.
"""

import io
import os
import shutil
import zipfile

import numpy as np
import pytest
import torch
from small_world import WORLD, tiny_env

import piloc.maps as maps
from piloc.cli import main
from piloc.maps.archive import archive_digest, read_archive
from piloc.maps.mapset import MapError
from piloc.train.checkpoints import (
    HEADER_KEY,
    PREVIOUS_CHECKPOINT_NAME,
    DamagedFileError,
    capture_rng,
    content_digest,
    convert_file,
    load_verified,
    restore_rng,
)
from piloc.train.config import TrainConfig
from piloc.train.mappo import train
from piloc.train.policy import load_policy

SHIPPED_ARCHIVE = maps.shipped_archive_path()


def tiny_config(**changes) -> TrainConfig:
    from small_world import TINY_NET

    values = dict(total_env_steps=4 * 8 * 3, num_envs=4, rollout_length=8, epochs=1, minibatches=2,
                  checkpoint_every=1, progress=False, torch_threads=1, network=TINY_NET, validate_every=0,
                  curriculum=False)
    values.update(changes)
    return TrainConfig(**values)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A real three-update MAPPO run folder: checkpoint.pt (update 3), checkpoint-previous.pt (2), policy.pt."""
    folder = tmp_path_factory.mktemp("integrity") / "run"
    train(tiny_config(), WORLD, folder, env_factory=tiny_env)
    return folder


def copy_run(run, tmp_path):
    target = tmp_path / "run"
    shutil.copytree(run, target)
    return target


def resume_error(folder) -> str:
    """The error resuming ``folder`` gives; it must be a one-line DamagedFileError that names the checkpoint."""
    with pytest.raises(DamagedFileError) as caught:
        train(tiny_config(total_env_steps=4 * 8 * 5), WORLD, folder, resume=True, env_factory=tiny_env)
    message = str(caught.value)
    assert "\n" not in message
    assert str(folder / "checkpoint.pt") in message
    return message


def flip_bytes(path, start, count):
    data = bytearray(path.read_bytes())
    for index in range(start, start + count):
        data[index] ^= 0xFF
    path.write_bytes(bytes(data))


# ============================================================ what a run writes
def test_a_run_keeps_its_last_two_checkpoints_and_both_verify(run):
    assert load_verified(run / "checkpoint.pt", ("checkpoint",))["update"] == 3
    assert load_verified(run / PREVIOUS_CHECKPOINT_NAME, ("checkpoint",))["update"] == 2
    assert "model" in load_verified(run / "policy.pt", ("policy",))
    # Still a plain torch file: torch.load with weights_only=True reads it, header included.
    header = torch.load(run / "checkpoint.pt", weights_only=True)[HEADER_KEY]
    assert header["kind"] == "checkpoint" and len(header["sha256"]) == 64


def test_the_random_generators_round_trip_through_plain_values():
    sampler = torch.Generator().manual_seed(5)
    np.random.seed(3)
    np.random.standard_normal()  # leaves a cached Gaussian in numpy's state
    state = capture_rng(sampler)
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    reloaded = torch.load(buffer, weights_only=True)
    expected = (np.random.standard_normal(3), torch.rand(2), torch.rand(2, generator=sampler))
    restore_rng(reloaded, sampler)
    again = (np.random.standard_normal(3), torch.rand(2), torch.rand(2, generator=sampler))
    assert np.array_equal(expected[0], again[0])
    assert torch.equal(expected[1], again[1]) and torch.equal(expected[2], again[2])


def test_the_digest_sees_every_value_and_refuses_objects():
    content = {"model": {"w": torch.ones(3)}, "update": 3, "name": "x"}
    digest = content_digest(content)
    assert content_digest({"update": 3, "name": "x", "model": {"w": torch.ones(3)}}) == digest, "key order"
    assert content_digest({**content, "update": 3.0}) != digest, "an int and a float differ"
    assert content_digest({**content, "model": {"w": torch.ones(3, dtype=torch.float64)}}) != digest
    assert content_digest({**content, "model": {"w": torch.ones(1, 3)}}) != digest, "shape counts"
    with pytest.raises(TypeError, match=r"content\['extra'\] is a ndarray"):
        content_digest({**content, "extra": np.zeros(2)})


class Died(Exception):
    """The process "died" at this file-system step."""


def steps_that_die_at(step, monkeypatch):
    """Make the ``step``-th torch.save, os.link or os.replace raise Died (steps count from 1)."""
    count = [0]

    def dying(real):
        def call(*args, **kwargs):
            count[0] += 1
            if count[0] == step:
                raise Died(f"step {step}: {real.__name__}")
            return real(*args, **kwargs)
        return call

    for owner, name in ((os, "replace"), (os, "link"), (torch, "save")):
        monkeypatch.setattr(owner, name, dying(getattr(owner, name)))
    return count


def test_a_kill_at_any_step_of_a_checkpoint_write_leaves_a_whole_checkpoint(tmp_path, monkeypatch):
    from piloc.train.checkpoints import save_checkpoint

    def content(update):
        return {"update": update, "model": {"w": torch.full((64,), float(update))}}

    step, steps = 1, None
    while steps is None or step <= steps:
        folder = tmp_path / f"die-at-{step}"
        folder.mkdir()
        save_checkpoint(content(1), folder / "checkpoint.pt")
        save_checkpoint(content(2), folder / "checkpoint.pt")
        with monkeypatch.context() as patch:
            count = steps_that_die_at(step, patch)
            try:
                save_checkpoint(content(3), folder / "checkpoint.pt")
                steps = count[0]  # the write that did not die: how many steps a write has
            except Died:
                pass
        # Whenever it died, checkpoint.pt is a whole verified checkpoint, the old one or the new one,
        # and the previous one verifies too: the one before it, or (died between keeping the old one
        # as the previous and renaming the new one in) the old one itself.
        latest = load_verified(folder / "checkpoint.pt", ("checkpoint",))["update"]
        previous = load_verified(folder / PREVIOUS_CHECKPOINT_NAME, ("checkpoint",))["update"]
        assert (latest, previous) in ((2, 1), (2, 2), (3, 2)), (step, latest, previous)
        step += 1
    assert steps >= 4, "the write, its rename, the previous one's link and rename, the new one's rename"
    assert (latest, previous) == (3, 2)


def test_without_hard_links_the_previous_checkpoint_is_a_copy(tmp_path, monkeypatch):
    from piloc.train.checkpoints import save_checkpoint

    def no_links(*args):
        raise OSError("this file system has no hard links")

    monkeypatch.setattr(os, "link", no_links)
    for update in (1, 2):
        save_checkpoint({"update": update, "model": {"w": torch.zeros(8)}}, tmp_path / "checkpoint.pt")
    assert load_verified(tmp_path / "checkpoint.pt", ("checkpoint",))["update"] == 2
    assert load_verified(tmp_path / PREVIOUS_CHECKPOINT_NAME, ("checkpoint",))["update"] == 1


def test_a_folder_holding_only_the_previous_checkpoint_is_not_trained_over(run, tmp_path):
    folder = copy_run(run, tmp_path)
    (folder / "checkpoint.pt").unlink()
    with pytest.raises(FileExistsError, match=f"already holds a run \\({PREVIOUS_CHECKPOINT_NAME}\\)"):
        train(tiny_config(), WORLD, folder, env_factory=tiny_env)
    with pytest.raises(FileNotFoundError, match=f"mv {folder / PREVIOUS_CHECKPOINT_NAME} {folder / 'checkpoint.pt'}"):
        train(tiny_config(total_env_steps=4 * 8 * 4), WORLD, folder, resume=True, env_factory=tiny_env)
    assert load_verified(folder / PREVIOUS_CHECKPOINT_NAME, ("checkpoint",))["update"] == 2


# ============================================================ damaged checkpoints
def test_flipped_weight_signs_are_caught_before_training_on_them(run, tmp_path):
    folder = copy_run(run, tmp_path)
    saved = torch.load(folder / "checkpoint.pt", weights_only=True)
    flipped = 0
    for value in saved["model"].values():
        if flipped < 1000 and value.is_floating_point():
            count = min(value.numel(), 1000 - flipped)
            value.view(-1)[:count] *= -1
            flipped += count
    assert flipped == 1000
    torch.save(saved, folder / "checkpoint.pt")
    message = resume_error(folder)
    assert "does not match the checksum" in message
    assert f"mv {folder / PREVIOUS_CHECKPOINT_NAME} {folder / 'checkpoint.pt'}" in message


def test_256_bytes_flipped_mid_file(run, tmp_path):
    folder = copy_run(run, tmp_path)
    path = folder / "checkpoint.pt"
    flip_bytes(path, path.stat().st_size // 2, 256)
    assert "damaged" in resume_error(folder)


def test_an_empty_checkpoint(run, tmp_path):
    folder = copy_run(run, tmp_path)
    (folder / "checkpoint.pt").write_bytes(b"")
    assert "is empty (0 bytes)" in resume_error(folder)


def test_random_bytes(run, tmp_path):
    folder = copy_run(run, tmp_path)
    (folder / "checkpoint.pt").write_bytes(np.random.default_rng(0).bytes(4096))
    message = resume_error(folder)
    assert "damaged" in message


def test_a_truncated_checkpoint(run, tmp_path):
    folder = copy_run(run, tmp_path)
    path = folder / "checkpoint.pt"
    path.write_bytes(path.read_bytes()[: path.stat().st_size * 2 // 3])
    assert "truncated or damaged" in resume_error(folder)


def test_an_empty_dict_and_a_policy_in_the_checkpoints_place(run, tmp_path):
    folder = copy_run(run, tmp_path)
    torch.save({}, folder / "checkpoint.pt")
    assert "has no 'piloc_file' header" in resume_error(folder)
    shutil.copyfile(folder / "policy.pt", folder / "checkpoint.pt")
    assert "is a piloc policy file; a checkpoint file is needed here" in resume_error(folder)


class RunsCode:
    """An object whose unpickling would write a file: what a hostile checkpoint does."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_a_pickle_that_runs_code_is_refused_without_running_it(run, tmp_path):
    folder = copy_run(run, tmp_path)
    marker = tmp_path / "code-ran"
    torch.save({"network": {}, "model": RunsCode(marker)}, folder / "checkpoint.pt")
    message = resume_error(folder)
    assert "does not unpickle" in message
    assert not marker.exists()


def test_the_previous_checkpoint_resumes_after_the_latest_is_damaged(run, tmp_path):
    folder = copy_run(run, tmp_path)
    (folder / "checkpoint.pt").write_bytes(b"")
    resume_error(folder)
    os.replace(folder / PREVIOUS_CHECKPOINT_NAME, folder / "checkpoint.pt")
    row = train(tiny_config(total_env_steps=4 * 8 * 4), WORLD, folder, resume=True, env_factory=tiny_env)
    assert row["update"] == 4
    assert load_verified(folder / PREVIOUS_CHECKPOINT_NAME, ("checkpoint",))["update"] == 3


def test_a_run_without_a_previous_checkpoint_says_to_start_again(run, tmp_path):
    folder = copy_run(run, tmp_path)
    (folder / PREVIOUS_CHECKPOINT_NAME).unlink()
    (folder / "checkpoint.pt").write_bytes(b"\0" * 100)
    assert "start the run again in a new --run-dir" in resume_error(folder)


# ============================================================ old-format files
def old_format(path):
    """Rewrite a verified checkpoint as the previous piloc wrote it: no header, numpy and Python RNG tuples."""
    saved = torch.load(path, weights_only=True)
    del saved[HEADER_KEY]
    rng = saved["rng"]
    numpy_state, python_state = rng["numpy"], rng["python"]
    rng["numpy"] = (numpy_state["bit_generator"], numpy_state["keys"].numpy().astype(np.uint32),
                    numpy_state["position"], numpy_state["has_gauss"], numpy_state["cached_gaussian"])
    rng["python"] = (python_state["version"], tuple(python_state["state"].tolist()), python_state["gauss_next"])
    torch.save(saved, path)


def test_an_old_checkpoint_says_how_to_convert_and_converts_exactly(run, tmp_path):
    folder = copy_run(run, tmp_path)
    original = load_verified(folder / "checkpoint.pt")
    old_format(folder / "checkpoint.pt")
    message = resume_error(folder)
    assert f"piloc convert-file {folder / 'checkpoint.pt'}" in message
    assert main(["convert-file", str(folder / "checkpoint.pt")]) == 0
    converted = load_verified(folder / "checkpoint.pt", ("checkpoint",))
    assert content_digest(converted) == content_digest(original)


def test_an_old_policy_file_says_how_to_convert(run, tmp_path):
    path = tmp_path / "policy.pt"
    saved = torch.load(run / "policy.pt", weights_only=True)
    del saved[HEADER_KEY]
    torch.save(saved, path)
    with pytest.raises(DamagedFileError, match="old-format piloc file .* piloc convert-file"):
        load_policy(path)
    convert_file(path)
    assert load_policy(path).act(tiny_env(WORLD, 2).reset(seed=0)).shape == (2, 2)


def test_the_command_line_prints_one_line(run, tmp_path, capsys):
    path = tmp_path / "policy.pt"
    shutil.copyfile(run / "policy.pt", path)
    flip_bytes(path, path.stat().st_size - 300, 8)
    assert main(["verify-file", str(path)]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and error.startswith("piloc verify-file: error: ") and str(path) in error
    assert main(["verify-file", str(run / "policy.pt")]) == 0
    assert "ok (policy" in capsys.readouterr().out


# ============================================================ the map archive
@pytest.fixture
def archive_copy(tmp_path, monkeypatch):
    """The shipped archive copied to ``tmp_path``, loaded in its place (the package's file is never touched)."""
    path = tmp_path / "dungeon-maps.npz"
    shutil.copyfile(str(SHIPPED_ARCHIVE), path)
    monkeypatch.setattr(maps, "shipped_archive_path", lambda: path)
    maps._shipped_archive.cache_clear()
    maps.load_dungeon.cache_clear()
    yield path
    maps._shipped_archive.cache_clear()
    maps.load_dungeon.cache_clear()


def map_error(path, capsys) -> str:
    """The one line ``piloc maps stats`` prints for the damaged ``path``, also raised by the API."""
    with pytest.raises(MapError) as caught:
        maps.load_dungeon("test")
    assert str(path) in str(caught.value) and "piloc maps build" in str(caught.value)
    assert main(["maps", "stats", "--split", "test"]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and str(path) in error
    return error


def test_the_shipped_archive_matches_its_recorded_digest():
    assert archive_digest(SHIPPED_ARCHIVE.read_bytes()) == maps.ARCHIVE_SHA256


def test_a_missing_archive(archive_copy, capsys):
    archive_copy.unlink()
    assert "is missing" in map_error(archive_copy, capsys)


def test_an_emptied_archive(archive_copy, capsys):
    archive_copy.write_bytes(b"")
    assert "is empty (0 bytes)" in map_error(archive_copy, capsys)


def test_a_truncated_archive(archive_copy, capsys):
    archive_copy.write_bytes(archive_copy.read_bytes()[:300_000])
    assert "damaged or truncated" in map_error(archive_copy, capsys)


@pytest.mark.parametrize("where", [0.5, 0.999])
def test_a_bit_flipped_archive(archive_copy, capsys, where):
    # Mid-file lands in compressed map data (CRC or zlib error); near the end, in the zip's directory.
    flip_bytes(archive_copy, int(archive_copy.stat().st_size * where) - 4, 1)
    assert "damaged" in map_error(archive_copy, capsys)


def test_an_archive_altered_into_another_valid_zip(archive_copy, capsys):
    with zipfile.ZipFile(archive_copy) as source:
        entries = {info.filename: source.read(info) for info in source.infolist()}
    grids = np.lib.format.read_array(io.BytesIO(entries["test_grids.npy"]))
    grids[0, 0] ^= 1
    buffer = io.BytesIO()
    np.lib.format.write_array(buffer, grids)
    entries["test_grids.npy"] = buffer.getvalue()
    with zipfile.ZipFile(archive_copy, "w") as target:
        for name, data in entries.items():
            target.writestr(name, data)
    read_archive(archive_copy.read_bytes())  # a readable archive...
    assert "does not match the checksum recorded in piloc" in map_error(archive_copy, capsys)  # ...but not ours


def test_a_foreign_npz_in_the_archives_place(archive_copy, capsys):
    buffer = io.BytesIO()
    np.savez(buffer, grids=np.zeros((2, 3)))
    archive_copy.write_bytes(buffer.getvalue())
    assert "does not match the checksum recorded in piloc" in map_error(archive_copy, capsys)


def test_pickle_is_never_used_for_maps(archive_copy):
    # An object array in an entry is refused, not unpickled.
    with zipfile.ZipFile(archive_copy) as source:
        entries = {info.filename: source.read(info) for info in source.infolist()}
    buffer = io.BytesIO()
    np.lib.format.write_array(buffer, np.array([object()], dtype=object), allow_pickle=True)
    entries["size.npy"] = buffer.getvalue()
    with zipfile.ZipFile(archive_copy, "w") as target:
        for name, data in entries.items():
            target.writestr(name, data)
    with pytest.raises(MapError, match="size.npy is not a readable array"):
        read_archive(archive_copy.read_bytes(), str(archive_copy))
