"""The transformers image-text-to-text backend on a tiny random Qwen2-VL built and saved here."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
from transformers import PreTrainedTokenizerFast, Qwen2VLConfig, Qwen2VLForConditionalGeneration
from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import Qwen2VLImageProcessorPil

from aeroact_ros.actions import parse_action
from aeroact_ros.policy import load_policy
from aeroact_ros.policy.decoding import action_candidates
from aeroact_ros.policy.hf_backend import HFVisionLanguagePolicy, chat_messages
from aeroact_ros.prompts import navigation_prompt

torch.set_num_threads(1)
SPECIALS = ["<|endoftext|>", "<|im_start|>", "<|im_end|>", "<|vision_start|>", "<|vision_end|>",
            "<|image_pad|>", "<|video_pad|>"]
CHAT_TEMPLATE = (
    "{% for m in messages %}<|im_start|>{{ m['role'] }}\n{% if m['content'] is string %}{{ m['content'] }}"
    "{% else %}{% for c in m['content'] %}{% if c['type'] == 'image' %}<|vision_start|><|image_pad|><|vision_end|>"
    "{% else %}{{ c['text'] }}{% endif %}{% endfor %}{% endif %}<|im_end|>\n{% endfor %}"
    "{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
)


@pytest.fixture(scope="module")
def qwen_dir(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("tiny_qwen2vl")
    bpe = Tokenizer(models.BPE())
    bpe.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    bpe.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(vocab_size=400, special_tokens=SPECIALS, show_progress=False,
                                  initial_alphabet=pre_tokenizers.ByteLevel.alphabet())
    bpe.train_from_iterator([navigation_prompt("fly to the tower", 2), *action_candidates()] * 3, trainer)
    tok = PreTrainedTokenizerFast(tokenizer_object=bpe, eos_token="<|im_end|>", pad_token="<|endoftext|>",
                                  chat_template=CHAT_TEMPLATE)
    ids = {t: tok.convert_tokens_to_ids(t) for t in SPECIALS}
    config = Qwen2VLConfig(
        text_config=dict(vocab_size=len(tok), hidden_size=64, intermediate_size=128, num_hidden_layers=2,
                         num_attention_heads=4, num_key_value_heads=2, bos_token_id=None,
                         rope_parameters={"rope_type": "default", "rope_theta": 10000.0, "mrope_section": [2, 3, 3]},
                         eos_token_id=ids["<|im_end|>"], pad_token_id=ids["<|endoftext|>"]),
        vision_config=dict(depth=1, embed_dim=32, hidden_size=64, num_heads=2, mlp_ratio=2, patch_size=14,
                           spatial_merge_size=2, temporal_patch_size=2),
        image_token_id=ids["<|image_pad|>"], video_token_id=ids["<|video_pad|>"],
        vision_start_token_id=ids["<|vision_start|>"], vision_end_token_id=ids["<|vision_end|>"],
    )
    Qwen2VLForConditionalGeneration(config).save_pretrained(path)
    tok.save_pretrained(path)
    Qwen2VLImageProcessorPil(min_pixels=56 * 56, max_pixels=56 * 56, patch_size=14, merge_size=2,
                             temporal_patch_size=2).save_pretrained(path)
    return path


def frames(k: int) -> list[np.ndarray]:
    rng = np.random.default_rng(k)
    return [rng.integers(0, 256, (60, 80, 3), dtype=np.uint8) for _ in range(k)]


def test_chat_messages_put_images_where_the_prompt_has_them():
    content = chat_messages(navigation_prompt("fly up", 3))[0]["content"]
    assert [c["type"] for c in content].count("image") == 3
    assert content[-1]["type"] == "text" and "fly up" in content[-1]["text"]


def test_free_decoding_runs_end_to_end(qwen_dir):
    pol = load_policy(str(qwen_dir), max_new_tokens=6)
    assert isinstance(pol, HFVisionLanguagePolicy)
    out = pol.decide(frames(3), "fly to the tower")
    assert isinstance(out, str) and out == pol.decide(frames(3), "fly to the tower")


def test_constrained_decoding_yields_a_valid_action(qwen_dir):
    pol = load_policy(str(qwen_dir), constrained=True)
    text = pol.decide(frames(2), "fly to the tower")
    assert text in action_candidates()
    assert parse_action(text)
