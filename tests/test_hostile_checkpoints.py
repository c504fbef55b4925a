"""Hostile checkpoint files, backbone and reflex alike, on copies of the shipped ones (their
digest added, as every checkpoint written now carries it): a flipped bit anywhere, a truncation,
metadata that lies about the sizes (with or without a recomputed digest), wrong dtypes, NaN
weights, a file without a digest. Each is a named CheckpointError on read, before any model of
the claimed sizes is allocated; none loads. The shipped files themselves predate the digest and
are verified against ``checkpoints.SHIPPED_CONTENT_DIGESTS``."""

import json
import re
import shutil

import pytest
import safetensors
import safetensors.torch
import torch

from unireflex_drake.checkpoints import (SHIPPED_CONTENT_DIGESTS, checkpoint_path,
                                         reflex_checkpoint_path)
from unireflex_drake.networks import checkpoint, reflex_checkpoint, upgrade_checkpoint
from unireflex_drake.networks.checkpoint import CheckpointError, load_checkpoint, write_safetensors
from unireflex_drake.networks.checkpoint_digest import DIGEST_KEY, content_digest
from unireflex_drake.networks.reflex_checkpoint import load_reflex

# (shipped file, metadata key, loader): the smallest backbone and the reflex trained on it
FILES = {"backbone": (lambda: checkpoint_path("flow"), checkpoint.FORMAT_KEY, load_checkpoint),
         "reflex": (lambda: reflex_checkpoint_path("flow"), reflex_checkpoint.FORMAT_KEY, load_reflex)}


@pytest.fixture(params=sorted(FILES))
def shipped(request, tmp_path):
    """(a copy of a shipped checkpoint with its digest inside, its metadata key, its loader)."""
    source, key, loader = FILES[request.param]
    copy = tmp_path / f"{request.param}.safetensors"
    shutil.copyfile(source(), copy)
    upgrade_checkpoint.upgrade(copy)
    return copy, key, loader


def _contents(path, key):
    with safetensors.safe_open(str(path), framework="pt") as f:
        return json.loads(f.metadata()[key]), {n: f.get_tensor(n).clone() for n in f.keys()}


def _bytes(t: torch.Tensor) -> torch.Tensor:
    return t.contiguous().reshape(-1).view(torch.uint8)


def _data_start(path) -> int:
    return 8 + int.from_bytes(path.read_bytes()[:8], "little")


def _flip(path, offset: int, bit: int = 0):
    data = bytearray(path.read_bytes())
    data[offset] ^= 1 << bit
    path.write_bytes(bytes(data))


def test_a_flipped_bit_in_the_tensor_data_is_refused_naming_both_digests(shipped):
    path, key, loader = shipped
    meta, before = _contents(path, key)
    start = _data_start(path)
    _flip(path, start + (path.stat().st_size - start) // 2, bit=3)
    after = _contents(path, key)[1]  # structurally intact: safetensors loads it
    changed = [n for n in before if not torch.equal(before[n], after[n])]
    assert len(changed) == 1  # one weight silently wrong, were it not for the digest
    with pytest.raises(CheckpointError) as error:
        loader(path)
    message = str(error.value)
    found = re.search(r"is damaged: the sha256 of its metadata and tensors is ([0-9a-f]{64}), the "
                      r"digest it was written with is ([0-9a-f]{64})", message)
    assert found and found.group(2) == meta[DIGEST_KEY] and found.group(1) != found.group(2)
    assert str(path) in message


def test_every_single_bit_flip_is_refused(shipped):
    """40 flips spread over the whole file (length field, JSON header, metadata, tensor bytes)."""
    path, key, loader = shipped
    original = path.read_bytes()
    size = len(original)
    for k in range(40):
        path.write_bytes(original)
        _flip(path, k * (size - 1) // 39, bit=k % 8)
        with pytest.raises(CheckpointError):
            loader(path)


def test_a_truncated_file_is_refused(shipped):
    path, key, loader = shipped
    original = path.read_bytes()
    start = _data_start(path)
    for length in (0, 7, start // 2, start, start + 1000, len(original) - 1):
        path.write_bytes(original[:length])
        with pytest.raises(CheckpointError, match="is not a readable safetensors file"):
            loader(path)


@pytest.mark.parametrize("what, lie, match", [
    ("backbone", {"width": 10**6}, r"does not fit the kind 'flow' \(latent width H = 1000000\).*"
                                   r"shape differences \[.*\(128,\) vs model \(1000000,\)"),
    ("backbone", {"depth": 5}, r"does not fit the kind 'flow'.*missing tensors \['blocks\.4\."),
    ("backbone", {"width": -4}, r"does not validate|cannot be built"),
    ("reflex", {"hidden_dim": 10**6}, r"does not fit the ReflexGRU of its metadata's sizes .*"
                                      r"'hidden_dim': 1000000.*shape differences"),
    ("reflex", {"latent_dim": 64}, r"does not fit the ReflexGRU.*shape differences"),
    ("reflex", {"hidden_dim": -3}, r"reflex sizes|cannot be built: hidden_dim must be >= 1"),
])
def test_metadata_that_lies_about_the_sizes_is_refused_before_allocating(what, lie, match, tmp_path):
    """A consistent liar (digest recomputed): the sizes are checked on the meta device, so a
    width of 10⁶ (10¹² parameters) is refused without allocating them."""
    source, key, loader = FILES[what]
    meta, tensors = _contents(source(), key)
    section = "config" if what == "backbone" else "dims"
    meta[section] = {**meta[section], **lie}
    liar = tmp_path / "liar.safetensors"
    write_safetensors(liar, key, meta, tensors)
    with pytest.raises(CheckpointError, match=match):
        loader(liar)
    # The same lie written by hand into a file with a digest, not recomputed: caught as damage.
    shutil.copyfile(source(), liar)
    upgrade_checkpoint.upgrade(liar)
    table = safetensors.safe_open(str(liar), framework="pt").metadata()
    safetensors.torch.save_file(tensors, str(liar), metadata={
        **table, key: json.dumps({**json.loads(table[key]), section: meta[section]}, sort_keys=True)})
    with pytest.raises(CheckpointError, match="is damaged: the sha256"):
        loader(liar)


def test_wrong_dtypes_nan_weights_and_missing_entries_are_refused(shipped, tmp_path):
    path, key, loader = shipped
    meta, tensors = _contents(path, key)
    name = next(n for n, t in tensors.items() if t.dtype == torch.float16 and t.ndim == 2)
    cases = [
        ({**tensors, name: tensors[name].to(torch.int8)}, meta,
         rf"dtype differences \['{re.escape(name)}: checkpoint torch\.int8 vs model torch\.float32'\]"),
        ({**tensors, name: tensors[name].clone().index_fill_(1, torch.tensor([0]), float("nan"))},
         meta, rf"non-finite values in tensors \['{re.escape(name)} \({tensors[name].shape[0]} of"),
        (tensors, {k: v for k, v in meta.items() if k not in ("config", "dims")},
         r"metadata lacks or mistypes (config|dims) \(expected a JSON dict, found NoneType\)"),
    ]
    for hostile, hostile_meta, match in cases:
        write_safetensors(path, key, hostile_meta, hostile)
        with pytest.raises(CheckpointError, match=match):
            loader(path)


def test_a_file_without_a_digest_is_refused_unless_shipped_and_upgrade_adds_one(shipped, capsys):
    path, key, loader = shipped
    meta, tensors = _contents(path, key)
    table = safetensors.safe_open(str(path), framework="pt").metadata()
    old = {k: v for k, v in meta.items() if k != DIGEST_KEY}
    safetensors.torch.save_file(tensors, str(path), metadata={**table, key: json.dumps(old)})
    loader(path)  # the shipped content, as shipped (no digest inside): listed, so it loads
    name = sorted(tensors)[0]
    tensors[name] = tensors[name].clone()
    tensors[name].view(-1)[0] += 1  # one value changed: no longer a shipped file
    safetensors.torch.save_file(tensors, str(path), metadata={**table, key: json.dumps(old)})
    with pytest.raises(CheckpointError, match=r"has no content digest \('content_sha256'\) and its "
                                              r"content \(sha256 [0-9a-f]{64}\) is none of the "
                                              r"shipped.*python -m unireflex_drake\.networks\."
                                              r"upgrade_checkpoint"):
        loader(path)
    assert upgrade_checkpoint.main([str(path)]) == 0
    assert "tensors bit-identical" in capsys.readouterr().out
    again, upgraded = _contents(path, key)
    assert {k: v for k, v in again.items() if k != DIGEST_KEY} == old
    assert upgraded.keys() == tensors.keys()
    for n, t in tensors.items():  # bit for bit
        assert upgraded[n].dtype == t.dtype and torch.equal(_bytes(upgraded[n]), _bytes(t)), n
    loader(path)
    _flip(path, path.stat().st_size - 5)  # upgrading a damaged file that has a digest: refused
    assert upgrade_checkpoint.main([str(path)]) == 2
    assert "is damaged" in capsys.readouterr().err


def test_the_shipped_checkpoints_are_their_listed_content_and_a_flip_in_one_is_refused(tmp_path):
    for kind in ("dp", "flow", "wam"):
        for path, read in ((checkpoint_path(kind), checkpoint.read_checkpoint),
                           (reflex_checkpoint_path(kind), reflex_checkpoint.read_reflex)):
            meta, tensors = read(path)  # verifies it
            digest = content_digest(meta, tensors)
            assert digest == SHIPPED_CONTENT_DIGESTS[path.name], path
            assert meta.get(DIGEST_KEY, digest) == digest, path  # a regenerated file's own digest
    copy = tmp_path / "flow.safetensors"
    shutil.copyfile(checkpoint_path("flow"), copy)
    start = _data_start(copy)
    _flip(copy, start + (copy.stat().st_size - start) // 3, bit=5)
    with pytest.raises(CheckpointError, match="is none of the shipped checkpoints'"):
        load_checkpoint(copy)
