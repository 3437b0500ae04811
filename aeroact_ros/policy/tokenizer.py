"""Text tokenizer for the from-scratch AeroAct model: byte-level BPE trained on our corpus.

Byte-level BPE never meets an unknown character (any byte is in the base alphabet) and decodes
back to the exact text, so action texts round-trip through `decode` for `parse_action`. GPT-2's
pre-tokenization keeps runs of digits together, so "15" is one number token rather than pieces
of neighbouring words.
"""
from __future__ import annotations

from collections.abc import Iterable

from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
from transformers import PreTrainedTokenizerFast

from aeroact_ros.prompts import IMAGE_TOKEN

PAD_TOKEN = "<pad>"
EOS_TOKEN = "<|endoftext|>"
#: Special tokens get the first ids, in this order, in every tokenizer we build.
SPECIAL_TOKENS = (PAD_TOKEN, EOS_TOKEN, IMAGE_TOKEN)


class TokenizerError(ValueError):
    """The corpus cannot produce a usable tokenizer."""


def build_tokenizer(corpus: Iterable[str], vocab_size: int = 2048, min_frequency: int = 2) -> PreTrainedTokenizerFast:
    """Train a byte-level BPE tokenizer on prompt/answer texts.

    Returns a `PreTrainedTokenizerFast` with pad, eos and `<image>` as special tokens; its
    `save_pretrained(dir)` writes `tokenizer.json`.
    """
    texts = [t for t in corpus if isinstance(t, str) and t]
    if not texts:
        raise TokenizerError("build_tokenizer needs a non-empty corpus of strings")
    if vocab_size < 256 + len(SPECIAL_TOKENS):
        raise TokenizerError(f"vocab_size={vocab_size} is below the byte alphabet (256) plus special tokens")
    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=vocab_size,
        min_frequency=min_frequency,
        special_tokens=list(SPECIAL_TOKENS),
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    tok.train_from_iterator(texts, trainer=trainer)
    return PreTrainedTokenizerFast(
        tokenizer_object=tok,
        pad_token=PAD_TOKEN,
        eos_token=EOS_TOKEN,
        extra_special_tokens={"image_token": IMAGE_TOKEN},
    )
