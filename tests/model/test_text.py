import pytest
import torch

from srvt_model.text import ByteTokenizer, InstructionEncoder, TextConfig, open_clip_available


def test_byte_tokenizer_pads_and_truncates():
    ids = ByteTokenizer(8)(["ab", "a much longer instruction"])
    assert ids.shape == (2, 8)
    assert ids[0].tolist() == [257, ord("a") + 1, ord("b") + 1, 258, 0, 0, 0, 0]
    assert ids[1, -1] == 258 and (ids[1] != 0).all()


def test_small_encoder_caches_ids_and_trains():
    enc = InstructionEncoder(TextConfig(encoder="small", width=16, layers=1, heads=2, context_length=16))
    assert enc.encoder.trainable and enc.out_dim == 16
    ids = enc.token_ids(["lift the cube", "stack", "lift the cube"])
    assert torch.equal(ids[0], ids[2]) and not torch.equal(ids[0], ids[1])
    assert len(enc._ids) == 2
    feats, valid = enc(ids)
    assert feats.shape == (3, 16, 16) and valid[1].sum() == len("stack") + 2
    feats.sum().backward()
    assert enc.encoder.embed.weight.grad is not None
    # different words give different features at the same positions
    assert not torch.allclose(feats[0, 1:4], feats[1, 1:4])


@pytest.mark.skipif(open_clip_available(), reason="open_clip is installed")
def test_auto_falls_back_to_small_and_clip_requires_open_clip():
    assert InstructionEncoder(TextConfig(encoder="auto", clip_weights="/nonexistent.pt")).encoder.trainable
    with pytest.raises(ImportError, match="open_clip"):
        InstructionEncoder(TextConfig(encoder="clip"))


def test_unknown_encoder_raises():
    with pytest.raises(ValueError, match="text encoder"):
        InstructionEncoder(TextConfig(encoder="bert"))
