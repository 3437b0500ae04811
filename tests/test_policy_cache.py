"""The visual-token and prompt-prefix KV caches change no decision, only the work per decision."""
from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from aeroact_ros.keyframes import KeyframeBuffer
from aeroact_ros.policy import AeroActPolicy, make_caches
from aeroact_ros.policy.cache import PrefixKVCache, VisualTokenCache, frame_key
from aeroact_ros.policy.decoding import DecodeCaches, _prefill, action_candidates, candidate_logprobs, generate
from aeroact_ros.policy.modeling import AeroActForCausalLM, ImageTokenMismatch
from aeroact_ros.policy.processing import FrameError
from tiny_model import tiny_model

torch.set_num_threads(1)
INSTRUCTION = "fly over the red tower then descend next to the water tank"


@pytest.fixture(scope="module")
def tiny():
    return tiny_model(INSTRUCTION, 3)


def episode_samples(n: int, k: int = 8, seed: int = 0) -> list[list[np.ndarray]]:
    """The keyframe samples of n decisions in one episode (frames shared across decisions)."""
    rng = np.random.default_rng(seed)
    buffer, samples = KeyframeBuffer(k), []
    for t in range(n):
        buffer.add(rng.integers(0, 256, (40, 56, 3), dtype=np.uint8), float(t))
        samples.append(buffer.sample())
    return samples


def caches_for(model, proc, prefix: bool) -> DecodeCaches:
    return DecodeCaches(VisualTokenCache(model, proc.image_size), PrefixKVCache() if prefix else None)


@pytest.mark.parametrize("prefix", [False, True])
def test_cached_logits_match_plain_over_an_episode(tiny, prefix):
    model, proc = tiny
    caches = caches_for(model, proc, prefix)
    extra = proc.encode_answer(action_candidates()[0])[:3]
    with torch.inference_mode():
        for frames in episode_samples(12):
            plain, _ = _prefill(model, proc, frames, INSTRUCTION, extra)
            cached, _ = _prefill(model, proc, frames, INSTRUCTION, extra, caches)
            torch.testing.assert_close(cached, plain, rtol=0, atol=1e-6)
    # 12 distinct frames each encoded once; the rest were hits.
    assert caches.visual.misses == 12 and caches.visual.hits > 12
    if prefix:
        # Prefix changes only when the prompt switches from one frame to history + current.
        assert caches.prefix.misses == 2 and caches.prefix.hits == 10


def test_cached_decisions_equal_plain_decisions(tiny):
    model, proc = tiny
    caches = caches_for(model, proc, prefix=True)
    cands = action_candidates()
    for frames in episode_samples(10, seed=1):
        plain = candidate_logprobs(model, proc, frames, INSTRUCTION, cands)
        cached = candidate_logprobs(model, proc, frames, INSTRUCTION, cands, caches)
        torch.testing.assert_close(cached, plain, rtol=0, atol=1e-4)
        assert generate(model, proc, frames, INSTRUCTION, constrained=True, caches=caches) == \
            generate(model, proc, frames, INSTRUCTION, constrained=True)
        assert generate(model, proc, frames, INSTRUCTION, constrained=True, selection="likelihood",
                        caches=caches) == cands[int(plain.argmax())]
        assert generate(model, proc, frames, INSTRUCTION, max_new_tokens=6, caches=caches) == \
            generate(model, proc, frames, INSTRUCTION, max_new_tokens=6)


def test_visual_cache_is_bounded_lru(tiny):
    model, proc = tiny
    cache = VisualTokenCache(model, proc.image_size, max_entries=3)
    frames = [np.full((48, 48, 3), v, np.uint8) for v in range(5)]
    tokens = cache.tokens(frames[:3])
    assert tokens.shape == (3, proc.tokens_per_image, model.config.text_config.hidden_size)
    cache.tokens(frames[:1])  # frame 0 is now the most recently used
    cache.tokens(frames[3:5])  # evicts frames 1 and 2
    assert len(cache) == 3
    before = cache.misses
    cache.tokens([frames[0], frames[4]])
    assert cache.misses == before
    cache.tokens([frames[1]])
    assert cache.misses == before + 1


def test_the_tower_patches_of_the_frames_just_encoded_are_kept(tiny, monkeypatch):
    from aeroact_ros.policy.cache import RECENT_PATCHES, tower_patches
    from aeroact_ros.policy.processing import preprocess_frames

    model, proc = tiny
    cache = VisualTokenCache(model, proc.image_size)
    frames = [np.full((48, 48, 3), v, np.uint8) for v in range(RECENT_PATCHES + 1)]
    cache.tokens(frames)
    with torch.no_grad():
        direct = model.vision_tower(pixel_values=preprocess_frames(frames[-1:], proc.image_size)).last_hidden_state[0]
    calls = []
    forward = model.vision_tower.forward
    monkeypatch.setattr(model.vision_tower, "forward", lambda *a, **kw: calls.append(1) or forward(*a, **kw))
    assert torch.allclose(cache.patch_tokens(frames[-1]), direct, atol=1e-6) and not calls  # kept: no tower pass
    forgotten = cache.patch_tokens(frames[0])  # no longer kept: computed
    assert calls and torch.allclose(forgotten, tower_patches(model, frames[:1], proc.image_size)[0])
    cache.clear()
    calls.clear()
    cache.patch_tokens(frames[-1])
    assert calls


def test_frame_key_is_content_not_identity():
    a = np.zeros((4, 4, 3), np.uint8)
    b = a.copy()
    assert frame_key(a) == frame_key(b)
    b[0, 0, 0] = 1
    assert frame_key(a) != frame_key(b)
    assert frame_key(a) != frame_key(np.zeros((4, 3, 4), np.uint8))  # same bytes, other shape
    assert frame_key(a[:, ::2]) == frame_key(np.ascontiguousarray(a[:, ::2]))


def test_bad_input_raises_typed_errors(tiny):
    model, proc = tiny
    cache = VisualTokenCache(model, proc.image_size)
    with pytest.raises(FrameError):
        cache.tokens([np.zeros((8, 8), np.uint8)])
    with pytest.raises(ValueError):
        VisualTokenCache(model, proc.image_size, max_entries=0)
    with pytest.raises(ValueError):
        DecodeCaches(None, PrefixKVCache())
    ids = torch.tensor([[proc.image_token_id] * proc.tokens_per_image])
    with pytest.raises(ImageTokenMismatch):
        model.embed_inputs(ids, image_features=torch.zeros(2, proc.tokens_per_image, 32))


def test_policy_cache_options_and_reset(tiny, tmp_path):
    model, proc = tiny
    model.save_pretrained(tmp_path)
    proc.save_pretrained(tmp_path)
    cached, plain = AeroActPolicy(tmp_path), AeroActPolicy(tmp_path, cache=False)
    assert plain.caches is None and cached.caches.prefix is not None
    assert make_caches(model, proc, prefix_cache=False).prefix is None
    for frames in episode_samples(6, seed=2):
        assert cached.decide(frames, INSTRUCTION) == plain.decide(frames, INSTRUCTION)
    assert len(cached.caches.visual) == 6
    cached.reset()
    assert len(cached.caches.visual) == 0 and len(cached.caches.prefix) == 0


def test_read_only_frames_are_hashed_once(tiny, monkeypatch):
    model, proc = tiny
    import aeroact_ros.policy.cache as cache_mod

    calls = []
    monkeypatch.setattr(cache_mod, "frame_key", lambda f: calls.append(1) or frame_key(f))
    cache = VisualTokenCache(model, proc.image_size)
    frozen = np.full((48, 48, 3), 7, np.uint8)
    frozen.flags.writeable = False
    writable = np.full((48, 48, 3), 9, np.uint8)
    for _ in range(3):
        cache.tokens([frozen, writable])
    assert len(calls) == 1 + 3  # the read-only frame once, the writable one every time
    writable[:] = 7  # in-place change: its key follows the content
    assert cache.keys_for([writable]) == cache.keys_for([frozen])


def test_packed_label_scoring_agrees_across_attention_implementations(tiny):
    # The tree-attention mask of the label trie must mean the same to the sdpa and eager kernels.
    model, proc = tiny
    frames, cands = episode_samples(5)[-1], action_candidates()
    eager = AeroActForCausalLM(copy.deepcopy(model.config)).eval()
    eager.load_state_dict(model.state_dict())
    eager.set_attn_implementation("eager")
    assert model.language_model.config._attn_implementation == "sdpa" != eager.language_model.config._attn_implementation
    torch.testing.assert_close(candidate_logprobs(eager, proc, frames, INSTRUCTION, cands),
                               candidate_logprobs(model, proc, frames, INSTRUCTION, cands), rtol=0, atol=1e-4)


def test_frozen_tower_cache_gives_the_same_loss_and_projector_gradients(tiny):
    from aeroact_ros.policy.cache import FrozenTowerCache
    from aeroact_ros.prompts import navigation_prompt
    from tiny_model import random_frames

    model, proc = copy.deepcopy(tiny[0]).train(), tiny[1]
    batch = proc.collate([proc(navigation_prompt(INSTRUCTION, 3), random_frames(3), action_candidates()[i])
                          for i in range(2)])
    cache = FrozenTowerCache(model)
    model.tower_cache = cache
    with pytest.raises(RuntimeError, match="frozen"):
        model(**batch)
    model.vision_tower.requires_grad_(False)

    def loss_and_grad():
        model.zero_grad()
        loss = model(**batch).loss
        loss.backward()
        return float(loss.detach()), model.projector.linear_1.weight.grad.clone()

    cached = loss_and_grad()
    assert len(cache) == 3 and cache.misses == 3  # the two samples share their three frames
    again = loss_and_grad()
    assert cache.hits == 3 and again[0] == pytest.approx(cached[0])
    model.tower_cache = None
    plain = loss_and_grad()
    assert plain[0] == pytest.approx(cached[0], rel=1e-5)
    torch.testing.assert_close(plain[1], cached[1], rtol=1e-4, atol=1e-6)
