"""Demonstration sets are read only inside their folder and only as written: symbolic links and
meta.json keys that leave the folder are refused (and nothing outside is opened), every file is
checked against manifest.json (SHA-256 + size), and metadata.json fields are type-checked,
naming the file and the field."""
import builtins
import io
import json
import os
import re
import shutil
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from torchrl_fmirl._safe_files import UnsafeFileError
from torchrl_fmirl.data import available_demonstrations, load_demonstrations, load_metadata, save_demonstrations
from torchrl_fmirl.data.demonstrations import rehash_demonstrations
from torchrl_fmirl.data.manifest import ManifestMismatchError, verify_manifest

ROOT = Path(__file__).resolve().parents[2]


def _demos(episodes=(3, 2, 4), obs_dim=6, act_dim=2) -> TensorDict:
    n = sum(episodes)
    done = torch.zeros(n, 1, dtype=torch.bool)
    done[torch.tensor(episodes).cumsum(0) - 1] = True
    return TensorDict({
        "observation": torch.randn(n, obs_dim), "action": torch.rand(n, act_dim) * 2 - 1,
        "episode": torch.repeat_interleave(torch.arange(len(episodes)), torch.tensor(episodes)),
        "next": {"observation": torch.randn(n, obs_dim), "done": done, "terminated": done.clone(),
                 "reward": torch.ones(n, 1), "success": done.clone()},
    }, batch_size=[n])


@pytest.fixture()
def demo_set(tmp_path) -> Path:
    return save_demonstrations(_demos(), tmp_path / "set", {"task": "pointmaze", "command": "test"})


@pytest.fixture()
def opened(monkeypatch):
    """Every path opened (builtins.open, io.open, os.open) while the test runs, resolved."""
    seen: list[Path] = []
    real_open, real_io_open, real_os_open = builtins.open, io.open, os.open

    def record(path):
        if isinstance(path, (str, os.PathLike)):
            seen.append(Path(os.path.realpath(path)))

    def open_(file, *args, **kwargs):
        record(file)
        return real_open(file, *args, **kwargs)

    def io_open(file, *args, **kwargs):
        record(file)
        return real_io_open(file, *args, **kwargs)

    def os_open(path, *args, **kwargs):
        record(path)
        return real_os_open(path, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", open_)
    monkeypatch.setattr(io, "open", io_open)
    monkeypatch.setattr(os, "open", os_open)
    return seen


def _outside(tmp_path) -> Path:
    out = tmp_path / "outside"
    out.mkdir(exist_ok=True)
    return out


def _none_inside(seen: list[Path], folder: Path) -> None:
    folder = Path(os.path.realpath(folder))
    assert not [p for p in seen if p == folder or folder in p.parents], f"opened outside the set: {seen}"


# ---------------------------------------------------------------- symbolic links
@pytest.mark.parametrize("link", ["tensordict/observation.memmap", "tensordict/next", "tensordict",
                                  "metadata.json", "tensordict/meta.json"])
def test_a_symlink_anywhere_in_a_set_is_refused_and_nothing_outside_is_read(tmp_path, demo_set, opened, link):
    """Bug: check_tensordict_dir / read_tensordict followed symbolic links, reading files outside the folder."""
    outside = _outside(tmp_path)
    entry = demo_set / link
    target = outside / entry.name
    (shutil.copytree if entry.is_dir() else shutil.copy)(entry, target)  # same content: only the link is wrong
    (shutil.rmtree if entry.is_dir() else os.unlink)(entry)
    entry.symlink_to(target, target_is_directory=target.is_dir())
    opened.clear()
    with pytest.raises(UnsafeFileError, match=rf"{re.escape(str(entry))}: refused, a symbolic link \(to "
                                              rf"{re.escape(str(target))}\)"):
        load_demonstrations(demo_set)
    _none_inside(opened, outside)
    with pytest.raises(UnsafeFileError, match="refused, a symbolic link"):
        load_metadata(demo_set)
    _none_inside(opened, outside)


def test_a_symlinked_replay_buffer_storage_is_refused(tmp_path):
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    from torchrl_fmirl.training.replay_checkpoint import load_replay_buffer, save_replay_buffer

    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(8), batch_size=2)
    rb.extend(TensorDict({"x": torch.arange(3.0)}, [3]))
    path = save_replay_buffer(rb, tmp_path / "replay_buffer", frames=3)
    storage = path / "storage"
    os.replace(storage, tmp_path / "elsewhere")
    storage.symlink_to(tmp_path / "elsewhere", target_is_directory=True)
    with pytest.raises(UnsafeFileError, match=rf"{re.escape(str(storage))}: refused, a symbolic link"):
        load_replay_buffer(TensorDictReplayBuffer(storage=LazyTensorStorage(8), batch_size=2), path)


# ---------------------------------------------------------------- meta.json keys
@pytest.mark.parametrize("key", ["../../outside/secret", "../metadata", "a/../../../outside/secret", "ABSOLUTE",
                                 "..", "sub\\..\\..\\secret"])
def test_a_meta_json_key_leaving_the_folder_is_refused_and_nothing_outside_is_read(tmp_path, demo_set, opened, key):
    """Bug: a meta.json key '../x' (or an absolute path) made read_tensordict read x.memmap outside the folder."""
    outside = _outside(tmp_path)
    n = 9
    secret = outside / "secret.memmap"
    secret.write_bytes(torch.arange(float(n)).numpy().tobytes())
    if key == "ABSOLUTE":
        key = str(outside / "secret")
    meta_file = demo_set / "tensordict" / "meta.json"
    meta = json.loads(meta_file.read_text())
    meta[key] = {"device": "cpu", "shape": [n], "dtype": "torch.float32", "is_nested": False}
    meta_file.write_text(json.dumps(meta))
    opened.clear()
    with pytest.raises(UnsafeFileError, match=rf"{re.escape(str(meta_file))}: entry {re.escape(repr(key))} refused: a "
                                              r"key names a file inside the folder"):
        load_demonstrations(demo_set)
    _none_inside(opened, outside)


# ---------------------------------------------------------------- manifest.json
def test_save_writes_a_manifest_of_every_file(demo_set):
    manifest = json.loads((demo_set / "manifest.json").read_text())
    files = sorted(p.relative_to(demo_set).as_posix() for p in demo_set.rglob("*")
                   if p.is_file() and p.name != "manifest.json")
    assert manifest["format"] == "torchrl_fmirl.manifest/1" and sorted(manifest["files"]) == files
    assert manifest["files"]["metadata.json"]["size"] == (demo_set / "metadata.json").stat().st_size
    assert verify_manifest(demo_set) == demo_set
    assert load_demonstrations(demo_set).shape == (9,)


def _flip_one_bit(file: Path, at: int = 0) -> None:
    data = bytearray(file.read_bytes())
    data[at] ^= 1  # the lowest mantissa bit of a float32: still finite, still plausible
    file.write_bytes(bytes(data))


@pytest.mark.parametrize("change", ["bit_flip", "edited_metadata", "added_file", "no_manifest"])
def test_a_file_differing_from_the_manifest_is_named(demo_set, change):
    """Bug: demonstration files had no checksum: a bit flip in the tensors loaded as data."""
    manifest = demo_set / "manifest.json"
    if change == "bit_flip":
        file = demo_set / "tensordict" / "next" / "observation.memmap"
        _flip_one_bit(file)
        match = (rf"{re.escape(str(file))}: SHA-256 differs from the one "
                 rf"recorded in {re.escape(str(manifest))}: the file changed after the set was written \(corrupted or "
                 r"edited\); "
                 r"refusing to load the set\. If the change is yours .*fmirl-rehash-demos")
    elif change == "edited_metadata":
        file = demo_set / "metadata.json"
        file.write_text(file.read_text().replace('"command": "test"', '"command": "tset"'))
        match = rf"{re.escape(str(file))}: SHA-256 differs"
    elif change == "added_file":
        file = demo_set / "notes.txt"
        file.write_text("x")
        match = rf"{re.escape(str(file))}: not listed in {re.escape(str(manifest))} \(added after the set was written\)"
    else:
        manifest.unlink()
        match = (rf"{re.escape(str(manifest))}: missing; a demonstration set lists the SHA-256 and size of each of its "
                 r"files there .*fmirl-rehash-demos")
    with pytest.raises(ManifestMismatchError, match=match):
        load_demonstrations(demo_set)
    # the user's own change: the re-hash tool checks the set, then writes a new manifest
    from torchrl_fmirl.recipes.tools import rehash_demos

    assert rehash_demos.main(["--check", str(demo_set)]) == 1
    assert rehash_demos.main([str(demo_set)]) == 0
    assert rehash_demos.main(["--check", str(demo_set)]) == 0
    load_demonstrations(demo_set)


def test_the_rehash_tool_does_not_bless_a_set_refused_for_another_reason(demo_set, tmp_path):
    from torchrl_fmirl.recipes.tools import rehash_demos

    before = (demo_set / "manifest.json").read_bytes()
    meta = json.loads((demo_set / "metadata.json").read_text())
    meta["action_dim"] = 3
    (demo_set / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"metadata.json records action_dim = 3 but .* holds 2"):
        rehash_demonstrations(demo_set)
    assert rehash_demos.main([str(demo_set)]) == 1
    assert (demo_set / "manifest.json").read_bytes() == before


def test_every_shipped_set_matches_its_manifest():
    names = available_demonstrations()
    assert len(names) >= 10
    for name in names:
        verify_manifest(name)


# ---------------------------------------------------------------- metadata.json fields
@pytest.mark.parametrize("field, value, what", [
    ("success_mean", "abc", r"a number in \[0, 1\] \(got str\)"),
    ("success_mean", 1.5, r"a number in \[0, 1\] \(got float\)"),
    ("return_mean", None, r"a finite number \(got NoneType\)"),
    ("num_episodes", 2.5, r"an integer >= 0 \(got float\)"),
    ("horizon", -1, r"an integer >= 0 \(got int\)"),
    ("task", 3, r"a string \(got int\)"),
    ("knobs", [1], r"an object \(knob name: value\) \(got list\)"),
])
def test_a_metadata_field_of_the_wrong_type_names_the_file_and_the_field(demo_set, field, value, what):
    """Bug: success_mean: "abc" in metadata.json failed later (formatting the demo score) without naming the file."""
    file = demo_set / "metadata.json"
    meta = json.loads(file.read_text())
    meta[field] = value
    file.write_text(json.dumps(meta))
    match = rf"{re.escape(str(file))}: field '{field}' = {re.escape(repr(value))} is not {what}; refusing the set"
    with pytest.raises(ValueError, match=match):
        load_metadata(demo_set)
    with pytest.raises(ValueError, match=match):
        load_demonstrations(demo_set)
    with pytest.raises(ValueError, match=rf"save_demonstrations: metadata: field '{field}'"):
        save_demonstrations(_demos(), demo_set.parent / "other", {field: value})
