"""Action decoding for the AeroAct model: free greedy generation or closed-set constrained decoding.

Constrained decoding scores every label text of the action space (`action_candidates`: each
primitive at 1..max_merge merged steps, plus stop) by its exact log-likelihood under the model and
returns the best, so the output always parses. The prompt is encoded once; the tokens every
candidate shares ("The next action is") extend that KV cache once; then the differing suffixes
run as one batch on top of the repeated cache.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from aeroact_ros.actions import action_text, get_space
from aeroact_ros.policy.modeling import AeroActForCausalLM
from aeroact_ros.policy.processing import AeroActProcessor, FrameError
from aeroact_ros.prompts import navigation_prompt


def action_candidates(space: str = "aerialvln", max_merge: int = 3) -> list[str]:
    """Every label text the action grammar allows: each move at 1..max_merge steps, and stop."""
    spec = get_space(space)
    texts = []
    for name in spec.names:
        counts = [1] if name == "stop" else range(1, max_merge + 1)
        texts.extend(action_text(name, count, spec) for count in counts)
    return texts


def token_trie(sequences: Sequence[Sequence[int]]) -> dict[int, dict]:
    """Nested dict trie of token sequences (each ends in a leaf {})."""
    root: dict[int, dict] = {}
    for seq in sequences:
        node = root
        for tok in seq:
            node = node.setdefault(tok, {})
    return root


def trie_allowed(trie: dict[int, dict], generated: Sequence[int], fallback: int) -> list[int]:
    """Tokens that keep `generated` on a path of `trie`; `fallback` (eos) once a path is complete."""
    node = trie
    for tok in generated:
        node = node.get(tok)
        if node is None:
            return [fallback]
    return list(node) or [fallback]


def _prefill(model: AeroActForCausalLM, processor: AeroActProcessor, frames: Sequence[np.ndarray],
             instruction: str, extra_ids: Sequence[int] = ()):
    """Run prompt (+ `extra_ids`) through the model once; return the logits of the last
    len(extra_ids) + 1 positions (all a paper-scale vocabulary can afford) and the KV cache."""
    if not frames:
        raise FrameError("decoding needs at least one frame (the current view)")
    sample = processor(navigation_prompt(instruction, len(frames)), frames)
    ids = torch.cat([sample["input_ids"], torch.tensor(list(extra_ids), dtype=torch.long)])
    out = model(input_ids=ids[None].to(model.device), pixel_values=sample["pixel_values"][None].to(model.device),
                use_cache=True, logits_to_keep=len(extra_ids) + 1)
    return out.logits[0], out.cache


@torch.inference_mode()
def greedy_generate(model: AeroActForCausalLM, processor: AeroActProcessor, frames: Sequence[np.ndarray],
                    instruction: str, max_new_tokens: int = 16) -> str:
    """Free-form greedy (temperature 0) decoding up to eos or `max_new_tokens`."""
    model.eval()
    logits, cache = _prefill(model, processor, frames, instruction)
    eos = processor.tokenizer.eos_token_id
    next_logits, generated = logits[-1], []
    for _ in range(max_new_tokens):
        token = int(next_logits.argmax())
        if token == eos:
            break
        generated.append(token)
        out = model(input_ids=torch.tensor([[token]], device=model.device), cache=cache, use_cache=True)
        next_logits, cache = out.logits[0, -1], out.cache
    return processor.tokenizer.decode(generated, skip_special_tokens=True)


def _common_prefix(seqs: Sequence[Sequence[int]]) -> int:
    n = min(len(s) for s in seqs)
    for i in range(n):
        if any(s[i] != seqs[0][i] for s in seqs):
            return i
    return n


@torch.inference_mode()
def candidate_logprobs(model: AeroActForCausalLM, processor: AeroActProcessor, frames: Sequence[np.ndarray],
                       instruction: str, candidates: Sequence[str]) -> torch.Tensor:
    """log p(candidate + eos | frames, prompt) for each candidate text, shape (len(candidates),).

    The shared token prefix's log-probability is included, so values are full sequence scores.
    """
    if not candidates:
        raise ValueError("candidate_logprobs needs at least one candidate")
    model.eval()
    seqs = [processor.encode_answer(text) for text in candidates]
    # Keep >= 1 token per candidate out of the shared part so each has a suffix to score.
    shared = min(_common_prefix(seqs), min(len(s) for s in seqs) - 1)
    logits, cache = _prefill(model, processor, frames, instruction, seqs[0][:shared])
    logp = torch.log_softmax(logits.float(), dim=-1)
    shared_score = sum(float(logp[i, tok]) for i, tok in enumerate(seqs[0][:shared]))
    suffixes = [s[shared:] for s in seqs]
    first = torch.tensor([s[0] for s in suffixes], device=logp.device)
    scores = logp[-1, first] + shared_score
    width = max(len(s) for s in suffixes)
    if width == 1:
        return scores.cpu()
    pad = processor.tokenizer.pad_token_id
    batch = torch.tensor([s + [pad] * (width - len(s)) for s in suffixes], device=model.device)
    valid = torch.tensor([[1] * len(s) + [0] * (width - len(s)) for s in suffixes], device=model.device)
    cache.batch_repeat_interleave(len(suffixes))
    past = torch.ones((len(suffixes), cache.get_seq_length()), dtype=torch.long, device=model.device)
    out = model(input_ids=batch[:, :-1], attention_mask=torch.cat([past, valid[:, :-1]], dim=1),
                cache=cache, use_cache=True)
    step_logp = torch.log_softmax(out.logits.float(), dim=-1).gather(-1, batch[:, 1:, None])[..., 0]
    return (scores + (step_logp * valid[:, 1:]).sum(dim=1)).cpu()


def generate(model: AeroActForCausalLM, processor: AeroActProcessor, frames: Sequence[np.ndarray],
             instruction: str, max_new_tokens: int = 16, constrained: bool = False,
             space: str = "aerialvln", max_merge: int = 3) -> str:
    """The model's action text for the navigation prompt over `frames` (deterministic).

    constrained=False: greedy free decoding (may produce text `parse_action` rejects).
    constrained=True: the most likely text of `action_candidates(space, max_merge)`.
    """
    if not constrained:
        return greedy_generate(model, processor, frames, instruction, max_new_tokens)
    candidates = action_candidates(space, max_merge)
    scores = candidate_logprobs(model, processor, frames, instruction, candidates)
    return candidates[int(scores.argmax())]
