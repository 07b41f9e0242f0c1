"""Encoders, the F_phi network, checkpoints and the estimator's batched and streaming forms."""

import numpy as np
import pytest
import torch

from harnesswam.errors import UserError
from harnesswam.progress.checkpoint import load_checkpoint, save_checkpoint
from harnesswam.progress.encoders import (
    EncoderConfig,
    EncoderKind,
    FrozenMobileNet,
    MobileNetV2,
    build_image_encoder,
    load_mobilenet_v2,
    mobilenet_weights_path,
)
from harnesswam.progress.estimator import ProgressEstimator
from harnesswam.progress.model import ProgressModelConfig, ProgressNet
from harnesswam.progress.text import TextKind
from harnesswam.types import Observation

VOCAB = ("open the top drawer", "pick up the red cube")


def test_mobilenet_state_dict_matches_packaged_weights_key_for_key():
    state = torch.load(mobilenet_weights_path(), map_location="cpu", weights_only=True)
    assert set(MobileNetV2().state_dict()) == set(state)
    net = load_mobilenet_v2()
    assert torch.equal(net.features[0][0].weight, state["features.0.0.weight"])
    assert float(net.features[1].conv[0][1].running_var.mean()) != 1.0  # ImageNet BN statistics, not defaults


def test_frozen_mobilenet_features_are_deterministic_and_frozen():
    enc = FrozenMobileNet(EncoderConfig(image_size=64, grid=2)).train()
    x = torch.rand(3, 3, 64, 64)
    a, b = enc(x), enc(x)
    assert a.shape == (3, 1280 * 4) and torch.equal(a, b)
    assert not any(p.requires_grad for p in enc.parameters())
    assert not enc.trunk.training


def test_siglip_without_local_weights_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="--siglip-path"):
        build_image_encoder(EncoderConfig(kind=EncoderKind.SIGLIP))
    with pytest.raises(UserError, match=r"config\.json"):
        build_image_encoder(EncoderConfig(kind=EncoderKind.SIGLIP, siglip_path=str(tmp_path)))


def _model(kind=EncoderKind.CNN, text=TextKind.LEARNED, seed=0):
    torch.manual_seed(seed)
    cfg = ProgressModelConfig(
        encoder=EncoderConfig(kind=kind, image_size=32), text=text, vocab=VOCAB, d_model=32, n_heads=2
    )
    return ProgressNet(cfg).eval()


def test_forward_shapes_ranges_and_prompt_conditioning():
    model = _model()
    with torch.no_grad():
        model.film.weight.normal_()  # FiLM starts at identity; perturb it so the prompt must matter
        feats = model.encode_frames(torch.randint(0, 255, (5, 2, 40, 40, 3), dtype=torch.uint8))[None]
        out = model(feats.expand(2, -1, -1, -1), torch.tensor([0, 1]))
    assert out.progress.shape == (2,) and out.bin_logits.shape == (2, 10)
    assert torch.all((out.progress >= 0) & (out.progress <= 1))
    assert torch.allclose(out.bins.sum(-1), torch.ones(2))
    assert not torch.allclose(out.progress[0], out.progress[1])


def test_last_output_sees_every_frame_of_the_window():
    model = _model()
    frames = torch.randint(0, 255, (5, 2, 32, 32, 3), dtype=torch.uint8)
    with torch.no_grad():
        base = model(model.encode_frames(frames)[None], torch.tensor([0])).progress
        changed = frames.clone()
        changed[0] = 255 - changed[0]  # the oldest frame
        other = model(model.encode_frames(changed)[None], torch.tensor([0])).progress
    assert not torch.allclose(base, other)


def _checkpoint(tmp_path, model, table=None):
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, model, table, metrics={"val": {"mae": 0.1}})
    return path


def test_checkpoint_roundtrip_reproduces_outputs(tmp_path):
    model = _model()
    path = _checkpoint(tmp_path, model)
    loaded = load_checkpoint(path)
    x = torch.rand(3, 5, 2, model.encoder.feature_dim)
    with torch.no_grad():
        assert torch.allclose(
            model(x, torch.tensor([0, 1, 1])).progress, loaded.model(x, torch.tensor([0, 1, 1])).progress
        )
    assert loaded.record["metrics"]["val"]["mae"] == 0.1


def test_frozen_encoder_weights_stay_out_of_the_checkpoint(tmp_path):
    model = _model(kind=EncoderKind.MOBILENET)
    path = _checkpoint(tmp_path, model)
    assert path.stat().st_size < 3_000_000
    assert not any(k.startswith("encoder.") for k in torch.load(path, weights_only=True)["state_dict"])
    load_checkpoint(path)


def test_bad_checkpoint_files_are_user_errors(tmp_path):
    with pytest.raises(UserError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(UserError, match="not a readable"):
        load_checkpoint(tmp_path / "junk.pt")


def _obs(frame, step):
    return Observation(agent_rgb=frame[0], wrist_rgb=frame[1], q=np.zeros(7), u=1.0, step=step)


def test_streaming_push_matches_batched_estimate(tmp_path):
    ckpt = _checkpoint(tmp_path, _model())
    est = ProgressEstimator.load(ckpt)
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 255, size=(9, 2, 48, 48, 3), dtype=np.uint8)
    prompt = "Pick up the  red cube"
    est.reset(prompt)
    pushed = [est.push(_obs(frames[t], t)) for t in range(9)]
    assert [e.step for e in pushed] == list(range(1, 10))
    assert {key[0] for key in est._traced} == {"encode", "heads"}  # push ran the traces, estimate runs eager
    eager = ProgressEstimator.load(ckpt, trace=False)
    eager.reset(prompt)
    assert [eager.push(_obs(frames[t], t)) for t in range(9)] == pushed  # the traces change no output bit
    for t in (0, 2, 8):
        window = frames[max(0, t - 4) : t + 1]
        p, c, bins = est.estimate(window, prompt)
        assert p.shape == () and bins.shape == (10,)
        assert float(p) == pytest.approx(pushed[t].progress, abs=1e-5)
        assert float(c) == pytest.approx(pushed[t].completion, abs=1e-5)
    batch = np.stack([frames[0:5], frames[4:9]])
    p, c, bins = est.estimate(batch, [prompt, "open the top drawer"])
    assert p.shape == (2,) and c.shape == (2,) and bins.shape == (2, 10)
    assert float(p[0]) == pytest.approx(float(est.estimate(frames[0:5], prompt)[0]), abs=1e-5)


def test_estimator_input_errors(tmp_path):
    est = ProgressEstimator.load(_checkpoint(tmp_path, _model()))
    frames = np.zeros((5, 2, 32, 32, 3), np.uint8)
    with pytest.raises(UserError, match="not in this checkpoint's vocabulary"):
        est.estimate(frames, "juggle the cubes")
    with pytest.raises(UserError, match="shape"):
        est.estimate(np.zeros((2, 32, 32, 3), np.uint8), VOCAB[0])
    with pytest.raises(UserError, match=r"1\.\.5"):
        est.estimate(np.zeros((7, 2, 32, 32, 3), np.uint8), VOCAB[0])
    with pytest.raises(UserError, match="reset"):
        est.push(_obs(frames[0], 0))


def test_minilm_estimator_embeds_unseen_prompts(tmp_path):
    from harnesswam.progress.text import MiniLMEmbedder

    table = torch.from_numpy(MiniLMEmbedder().embed(VOCAB))
    est = ProgressEstimator.load(_checkpoint(tmp_path, _model(text=TextKind.MINILM), table))
    frames = np.random.default_rng(1).integers(0, 255, size=(5, 2, 32, 32, 3), dtype=np.uint8)
    known = est.text_input([VOCAB[1]])
    assert torch.allclose(known[0], table[1])
    p, _, _ = est.estimate(frames, "pick up the blue cube")  # outside the vocabulary: embedded on demand
    assert 0.0 <= float(p) <= 1.0
    unseen = est.text_input(["pick up the blue cube"])[0]
    assert 0.6 < float(unseen @ table[1]) < 0.999
