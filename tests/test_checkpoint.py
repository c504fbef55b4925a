"""Backbone checkpoints: exact fp32 round trip, fp16 storage within tolerance, refusal of another
kind / width / tensor set (naming both), no overwrite unless asked, no pickle."""

import json
import os

import pytest
import safetensors
import safetensors.torch
import torch

from backbone_fixtures import KINDS, TINY, one_torch_thread, random_obs, tiny_backbone  # noqa: F401
from unireflex_drake.networks import (
    CheckpointError, load_checkpoint, load_into, make_backbone, read_checkpoint, save_checkpoint)
from unireflex_drake.networks.checkpoint import write_safetensors

# fp16 storage: sampled actions within this many action std of the fp32 model's (same seed).
# Measured max: 2e-2 (DP: 20 DDIM steps amplify the rounding), 1e-3 (flow, wam).
FP16_ACTION_TOL = 0.05


def _sample(model, seed=0):
    obs = random_obs(4, seed=1)
    return model.sample_chunk(obs, torch.Generator().manual_seed(seed), torch.tensor([0, 1, 2, 4]))


@pytest.mark.parametrize("kind", KINDS)
def test_fp32_round_trip_is_exact(kind, tmp_path):
    model = tiny_backbone(kind)
    path = save_checkpoint(model, tmp_path / f"{kind}.safetensors", info={"note": "test"})
    loaded = load_checkpoint(path, kind=kind)
    assert type(loaded) is type(model) and loaded.config == model.config and not loaded.training
    mine, theirs = model.state_dict(), loaded.state_dict()
    assert mine.keys() == theirs.keys()
    for name in mine:  # weights, normaliser, (wam) tokenizer: bit for bit
        assert torch.equal(mine[name], theirs[name]), name
    a, z = _sample(model)
    a2, z2 = _sample(loaded)
    assert torch.equal(a, a2) and torch.equal(z, z2)
    meta, _ = read_checkpoint(path)
    assert meta["kind"] == kind and meta["info"] == {"note": "test"} and meta["parameter_dtype"] == "float32"
    assert [p.name for p in tmp_path.iterdir()] == [f"{kind}.safetensors"]  # no temporary left


@pytest.mark.parametrize("kind", KINDS)
def test_fp16_storage(kind, tmp_path):
    model = tiny_backbone(kind)
    path = save_checkpoint(model, tmp_path / "half.safetensors", half=True)
    full = save_checkpoint(model, tmp_path / "full.safetensors")
    assert os.path.getsize(path) < 0.6 * os.path.getsize(full)
    with safetensors.safe_open(str(path), framework="pt") as f:
        assert f.get_tensor("action_std").dtype == torch.float32
        assert f.get_tensor(next(n for n, _ in model.named_parameters())).dtype == torch.float16
    loaded = load_checkpoint(path)
    for name, p in model.named_parameters():  # fp32 again, equal to the fp16-rounded weights
        q = loaded.get_parameter(name)
        assert q.dtype == torch.float32 and torch.equal(q, p.detach().half().float()), name
    assert torch.equal(loaded.obs_std, model.obs_std)  # the normaliser is not rounded
    a, z = _sample(model)
    a2, z2 = _sample(loaded)
    assert ((a2 - a) / model.action_std).abs().max() < FP16_ACTION_TOL
    assert not torch.equal(a, a2)  # it is a real rounding, not a float32 copy


def test_another_kind_or_width_is_refused_naming_both(tmp_path):
    dp = save_checkpoint(tiny_backbone("dp"), tmp_path / "dp.safetensors")
    with pytest.raises(CheckpointError, match=r"kind 'dp' \(latent width H = 16\); expected kind 'flow'"):
        load_checkpoint(dp, kind="flow")
    with pytest.raises(CheckpointError, match=r"kind 'dp' \(latent width H = 16\); the model is kind "
                                              r"'flow' \(latent width H = 32\)"):
        load_into(tiny_backbone("flow"), dp)
    narrow = save_checkpoint(tiny_backbone("flow"), tmp_path / "flow32.safetensors")
    wide = tiny_backbone("flow", width=48, heads=2)
    with pytest.raises(CheckpointError, match=r"H = 32.*H = 48.*width: checkpoint 32 vs model 48"):
        load_into(wide, narrow)
    with pytest.raises(CheckpointError, match=r"width: expected 48, found 32"):
        load_checkpoint(narrow, expect={"width": 48})
    with pytest.raises(CheckpointError, match=r"latent_dim: expected 64, found 32"):
        load_checkpoint(narrow, expect={"latent_dim": 64})
    same = tiny_backbone("flow", seed=9)
    load_into(same, narrow)  # the same kind and config loads
    assert torch.equal(same.action_out_proj.weight, load_checkpoint(narrow).action_out_proj.weight)


def test_tensor_differences_are_named(tmp_path):
    model = tiny_backbone("flow")
    path = save_checkpoint(model, tmp_path / "ok.safetensors")
    meta, tensors = read_checkpoint(path)
    tensors.pop("final_norm.bias")
    tensors["extra.weight"] = torch.zeros(2)
    tensors["action_out_proj.weight"] = torch.zeros(20, 31)
    bad = tmp_path / "bad.safetensors"  # consistent (its digest recomputed), but not this model's
    write_safetensors(bad, "unireflex_backbone", meta, tensors)
    with pytest.raises(CheckpointError) as error:
        load_checkpoint(bad)
    message = str(error.value)
    assert "missing tensors ['final_norm.bias']" in message and "unexpected tensors ['extra.weight']" in message
    assert "action_out_proj.weight: checkpoint (20, 31) vs model (20, 32)" in message


def test_not_a_checkpoint(tmp_path):
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json at all")
    with pytest.raises(CheckpointError, match="not a readable safetensors file"):
        load_checkpoint(garbage)
    plain = tmp_path / "plain.safetensors"
    safetensors.torch.save_file({"w": torch.zeros(2)}, str(plain))
    with pytest.raises(CheckpointError, match="not a unireflex backbone checkpoint"):
        load_checkpoint(plain)
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "absent.safetensors")


def test_a_truncated_or_damaged_file_is_a_named_error(tmp_path):
    path = save_checkpoint(tiny_backbone("dp"), tmp_path / "ok.safetensors")
    data = path.read_bytes()
    truncated = tmp_path / "truncated.safetensors"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="not a readable safetensors file"):
        load_checkpoint(truncated)
    meta = safetensors.safe_open(str(path), framework="pt").metadata()
    tensors = safetensors.torch.load_file(str(path))
    for key, text in meta.items():  # our metadata damaged, the safetensors header intact
        damaged = tmp_path / "damaged.safetensors"
        safetensors.torch.save_file(tensors, str(damaged), metadata={key: text[:-3]})
        with pytest.raises(CheckpointError, match="metadata is not JSON"):
            load_checkpoint(damaged)
        safetensors.torch.save_file(tensors, str(damaged), metadata={key: "[1, 2]"})
        with pytest.raises(CheckpointError, match="a JSON list, expected an object"):
            load_checkpoint(damaged)


def test_no_overwrite_unless_asked(tmp_path):
    path = save_checkpoint(tiny_backbone("wam"), tmp_path / "w.safetensors")
    before = path.read_bytes()
    with pytest.raises(FileExistsError, match="overwrite=True"):
        save_checkpoint(tiny_backbone("wam", seed=1), path)
    assert path.read_bytes() == before
    save_checkpoint(tiny_backbone("wam", seed=1), path, overwrite=True)
    assert path.read_bytes() != before


def test_config_is_stored_resolved_and_json(tmp_path):
    path = save_checkpoint(tiny_backbone("dp"), tmp_path / "dp.safetensors")
    raw = safetensors.safe_open(str(path), framework="pt").metadata()["unireflex_backbone"]
    config = json.loads(raw)["config"]
    assert config == {**make_backbone("dp").config.to_dict(), **TINY["dp"]}  # every field, resolved
    assert config["task_names"][0] == "plug_charger" and config["num_inference_steps"] == 20


@pytest.mark.parametrize("kind", KINDS)
def test_default_checkpoints_are_a_few_megabytes_in_half(kind, tmp_path):
    path = save_checkpoint(make_backbone(kind), tmp_path / "b.safetensors", half=True)
    assert os.path.getsize(path) < 5e6
