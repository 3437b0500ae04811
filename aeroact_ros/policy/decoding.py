"""Action decoding for the AeroAct model: free greedy generation or closed-set constrained decoding.

Constrained decoding scores every label text of the action space (`action_candidates`: each
primitive at 1..max_merge merged steps, plus stop) token by token under the model and returns the
one greedy decoding restricted to that grammar picks (or, optionally, the most likely whole text),
so the output always parses. The prompt is encoded once; the tokens every
candidate shares ("The next action is") extend that KV cache once; then the differing suffixes,
packed as a token trie, run as one sequence with a tree attention mask over that cache (greedy
selection feeds only the trie's tokens that lead to a branch: `trie_greedy`).
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from aeroact_ros.actions import action_text, get_space
from aeroact_ros.policy.cache import PrefixKVCache, VisualTokenCache
from aeroact_ros.policy.modeling import AeroActForCausalLM
from aeroact_ros.policy.processing import AeroActProcessor, FrameError
from aeroact_ros.prompts import DONE


def action_candidates(space: str = "aerialvln", max_merge: int = 3) -> list[str]:
    """Every label text the action grammar allows: each move at 1..max_merge steps, and stop."""
    spec = get_space(space)
    texts = []
    for name in spec.names:
        counts = [1] if name == "stop" else range(1, max_merge + 1)
        texts.extend(action_text(name, count, spec) for count in counts)
    return texts


@dataclass
class DecodeCaches:
    """Optional caches for `generate` (see `aeroact_ros.policy.cache`); None fields are off.

    The prefix KV cache needs the visual cache (it is keyed by the first frame's content key).
    """

    visual: VisualTokenCache | None = None
    prefix: PrefixKVCache | None = None

    def __post_init__(self) -> None:
        if self.prefix is not None and self.visual is None:
            raise ValueError("the prefix KV cache is keyed by visual-cache frame keys: give a visual cache too")

    def clear(self) -> None:
        for cache in (self.visual, self.prefix):
            if cache is not None:
                cache.clear()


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
             instruction: str, extra_ids: Sequence[int] = (), caches: DecodeCaches | None = None,
             previous: Sequence[str] = (), part: int = 0):
    """Run prompt (+ `extra_ids`) through the model once; return the logits of the last
    len(extra_ids) + 1 positions (all a paper-scale vocabulary can afford) and the KV cache.

    With `caches`, visual tokens come from the visual-token cache and the KV of the prompt up to
    the end of the first frame from the prefix cache; the values are those of the plain path up
    to float rounding (tests/test_policy_cache.py)."""
    if not frames:
        raise FrameError("decoding needs at least one frame (the current view)")
    prompt = processor.navigation_prompt(instruction, len(frames), previous, part)
    keep = len(extra_ids) + 1
    if caches is None or caches.visual is None:
        sample = processor(prompt, frames)
        ids = torch.cat([sample["input_ids"], torch.tensor(list(extra_ids), dtype=torch.long)])
        out = model(input_ids=ids[None].to(model.device), pixel_values=sample["pixel_values"][None].to(model.device),
                    use_cache=True, logits_to_keep=keep)
        return out.logits[0], out.cache
    keys = caches.visual.keys_for(frames)
    ids = torch.tensor([*processor.encode_prompt(prompt, len(frames)), *extra_ids], device=model.device)
    embeds = model.embed_inputs(ids[None], image_features=caches.visual.tokens(frames, keys))
    if caches.prefix is None:
        out = model(inputs_embeds=embeds, use_cache=True, logits_to_keep=keep)
        return out.logits[0], out.cache
    # The prefix ends after the first frame's placeholders; it is never empty and the prompt
    # text after it always outlasts `keep`.
    split = int((ids == processor.image_token_id).nonzero()[0]) + processor.tokens_per_image
    prefix_key = (tuple(ids[:split].tolist()), keys[0])
    cache = caches.prefix.get(prefix_key)
    if cache is None:
        cache = model(inputs_embeds=embeds[:, :split], use_cache=True, logits_to_keep=1).cache
        caches.prefix.put(prefix_key, cache)
    out = model(inputs_embeds=embeds[:, split:], cache=cache, use_cache=True, logits_to_keep=keep)
    return out.logits[0], out.cache


@torch.inference_mode()
def greedy_generate(model: AeroActForCausalLM, processor: AeroActProcessor, frames: Sequence[np.ndarray],
                    instruction: str, max_new_tokens: int = 16, caches: DecodeCaches | None = None,
                    previous: Sequence[str] = (), answer_prefix: str = "", part: int = 0) -> str:
    """Free-form greedy (temperature 0) decoding up to eos or `max_new_tokens`. `answer_prefix` is
    forced as the answer's start (a sight model told what the frame shows) and returned with the rest."""
    model.eval()
    forced = processor.encode_answer(answer_prefix)[:-1] if answer_prefix else []
    logits, cache = _prefill(model, processor, frames, instruction, forced, caches=caches, previous=previous, part=part)
    return answer_prefix + _greedy_continue(model, processor, logits[-1], cache, max_new_tokens)


def _extend(model: AeroActForCausalLM, cache: Any, ids: Sequence[int], keep: int) -> tuple[torch.Tensor, Any]:
    """Feed `ids` after `cache`: (logits of the last `keep` positions, the extended cache)."""
    out = model(input_ids=torch.tensor([list(ids)], device=model.device), cache=cache, use_cache=True,
                logits_to_keep=keep)
    return out.logits[0], out.cache


def _greedy_continue(model: AeroActForCausalLM, processor: AeroActProcessor, next_logits: torch.Tensor,
                     cache: Any, max_new_tokens: int, place: Callable[[str], str | None] | None = None,
                     then: Sequence[str] = ()) -> str:
    """Greedy decoding on from `next_logits` and `cache`; with `place`, the sight sentence it
    gives is forced once the model has named the landmark, and with `then` (candidate texts) what
    follows that sentence is the one of them greedy decoding restricted to them picks."""
    tokenizer = processor.tokenizer
    eos, generated = tokenizer.eos_token_id, []
    for _ in range(max_new_tokens):
        token = int(next_logits.argmax())
        if token == eos:
            break
        generated.append(token)
        step = [token]
        if place is not None:
            said = tokenizer.decode(generated, skip_special_tokens=True)
            if said.endswith(" is"):  # the landmark is named: the rest of the sight is `place`'s
                rest, place = _sight_rest(processor, said, place), None
                if rest is not None:
                    if then:
                        return said + rest[0] + _choose(model, processor, step + rest[1], next_logits, cache, then)
                    step += rest[1]
                    generated += rest[1]
        logits, cache = _extend(model, cache, step, 1)
        next_logits = logits[-1]
    return tokenizer.decode(generated, skip_special_tokens=True)


def _sight_rest(processor: AeroActProcessor, said: str, place: Callable[[str], str | None]
                ) -> tuple[str, list[int]] | None:
    """The rest of the sight sentence of the landmark `said` (the answer so far, "[Done. ]<name> is")
    has just named, as `place` writes it: (text, token ids); None when `place` cannot place it."""
    name = said.removesuffix(" is").strip().removeprefix(DONE).strip()
    sight = place(name)
    if sight is None:
        return None
    rest = sight.removeprefix(f"{name} is")
    return rest, processor.tokenizer(rest, add_special_tokens=False)["input_ids"]


def _choose(model: AeroActForCausalLM, processor: AeroActProcessor, chain: Sequence[int], logits: torch.Tensor,
            cache: Any, texts: Sequence[str]) -> str:
    """" " + the one of `texts` greedy decoding restricted to them picks after the forced tokens
    `chain` (`logits`: the row that predicts chain[0], given `cache`), all scored in one pass: the
    chain and the texts as one token trie over the cache. The texts follow after a space, as in the
    answers trained on."""
    seqs = [[*chain, *processor.encode_answer(f" {text}")] for text in texts]
    return f" {texts[trie_greedy(model, seqs, logits, cache)]}"


@torch.inference_mode()
def placed_generate(model: AeroActForCausalLM, processor: AeroActProcessor, frames: Sequence[np.ndarray],
                    instruction: str, place: Callable[[str], str | None], max_new_tokens: int = 16,
                    caches: DecodeCaches | None = None, previous: Sequence[str] = (), part: int = 0,
                    candidates: Sequence[str] = (), openings: Sequence[str] = ()) -> str:
    """Free greedy decoding of a sight answer whose sentence another reader writes: once the model
    has written a landmark's name and " is", `place(name)` gives the whole sight sentence (None: the
    model goes on itself), its rest is forced in the same pass, and the model writes on (the action).

    With `candidates` (action texts), what it writes on is the candidate greedy decoding restricted
    to them picks, scored in one more pass over a token trie (as `generate(constrained=True)`); with
    `openings` ("[Done. ]<name> is" texts), the answer's start is so picked among them (one pass):
    in each case the same text as free decoding whenever that is one of them, in one model call
    instead of one per token.
    """
    model.eval()
    if not openings:
        logits, cache = _prefill(model, processor, frames, instruction, caches=caches, previous=previous, part=part)
        return _greedy_continue(model, processor, logits[-1], cache, max_new_tokens, place, candidates)
    seqs = [processor.encode_answer(text)[:-1] for text in openings]
    shared, logits, cache = _prefill_shared(model, processor, frames, instruction, seqs, caches, previous, part)
    past = cache.get_seq_length()
    pick = trie_greedy(model, [s[shared:] for s in seqs], logits[-1], cache)
    if cache.get_seq_length() > past:  # drop the openings' tokens the scoring pass added
        cache.crop(past - cache.get_seq_length())
    chain, said = seqs[pick][shared:], openings[pick]
    rest = _sight_rest(processor, said, place)
    if rest is not None:
        said += rest[0]
        chain = [*chain, *rest[1]]
        if candidates:
            return said + _choose(model, processor, chain, logits[-1], cache, candidates)
    logits, cache = _extend(model, cache, chain, 1)
    return said + _greedy_continue(model, processor, logits[-1], cache, max_new_tokens)


@torch.inference_mode()
def answer(model: AeroActForCausalLM, processor: AeroActProcessor, frames: Sequence[np.ndarray], prompt: str,
           max_new_tokens: int = 24) -> str:
    """Greedy answer to any task prompt over `frames`, e.g. `spatial_prompt(question)` with one frame:
    what the auxiliary tasks taught the model, measurable on its own."""
    model.eval()
    sample = processor(prompt, frames)
    out = model(input_ids=sample["input_ids"][None].to(model.device),
                pixel_values=sample["pixel_values"][None].to(model.device), use_cache=True, logits_to_keep=1)
    return _greedy_continue(model, processor, out.logits[0, -1], out.cache, max_new_tokens)


def _prefill_shared(model: AeroActForCausalLM, processor: AeroActProcessor, frames: Sequence[np.ndarray],
                    instruction: str, seqs: Sequence[Sequence[int]], caches: DecodeCaches | None,
                    previous: Sequence[str], part: int) -> tuple[int, torch.Tensor, Any]:
    """`_prefill` with the tokens all of `seqs` share (keeping >= 1 token of each out of it, so each
    has a suffix to score): (how many, the logits of those positions and the next, the KV cache)."""
    shared = min(_common_prefix(seqs), min(len(s) for s in seqs) - 1)
    logits, cache = _prefill(model, processor, frames, instruction, seqs[0][:shared], caches, previous, part)
    return shared, logits, cache


def _common_prefix(seqs: Sequence[Sequence[int]]) -> int:
    n = min(len(s) for s in seqs)
    for i in range(n):
        if any(s[i] != seqs[0][i] for s in seqs):
            return i
    return n


@torch.inference_mode()
def candidate_token_logprobs(model: AeroActForCausalLM, processor: AeroActProcessor, frames: Sequence[np.ndarray],
                             instruction: str, candidates: Sequence[str], caches: DecodeCaches | None = None,
                             previous: Sequence[str] = (), part: int = 0) -> tuple[list[list[int]], list[torch.Tensor]]:
    """Each candidate's tokens (text + eos) and the log-probability of each token given the prompt
    and the candidate's earlier tokens: ([ids], [tensor of len(ids)]) per candidate."""
    if not candidates:
        raise ValueError("candidate_logprobs needs at least one candidate")
    model.eval()
    seqs = [processor.encode_answer(text) for text in candidates]
    shared, logits, cache = _prefill_shared(model, processor, frames, instruction, seqs, caches, previous, part)
    logp = torch.log_softmax(logits.float(), dim=-1)
    shared_lp = logp[torch.arange(shared), torch.tensor(seqs[0][:shared], dtype=torch.long)]
    suffixes = [s[shared:] for s in seqs]
    first = logp[-1, torch.tensor([s[0] for s in suffixes], device=logp.device)]
    rest = (_suffix_logprobs(model, cache, suffixes) if max(len(s) for s in suffixes) > 1
            else [first.new_zeros(0)] * len(suffixes))
    return seqs, [torch.cat([shared_lp, first[c:c + 1], rest[c]]).cpu() for c in range(len(seqs))]


def candidate_logprobs(model: AeroActForCausalLM, processor: AeroActProcessor, frames: Sequence[np.ndarray],
                       instruction: str, candidates: Sequence[str],
                       caches: DecodeCaches | None = None) -> torch.Tensor:
    """log p(candidate + eos | frames, prompt) for each candidate text, shape (len(candidates),).

    The shared token prefix's log-probability is included, so values are full sequence scores.
    """
    _, token_lps = candidate_token_logprobs(model, processor, frames, instruction, candidates, caches)
    return torch.stack([lp.sum() for lp in token_lps])


def grammar_greedy(seqs: Sequence[Sequence[int]], token_lps: Sequence[torch.Tensor]) -> int:
    """Index of the candidate greedy decoding picks when restricted to the candidates' token trie.

    At each position the most likely token among the surviving candidates' next tokens wins (all
    candidates with the same prefix share that token's conditional log-probability), exactly as
    free greedy decoding would choose whenever its choice is still inside the grammar.
    """
    alive = list(range(len(seqs)))
    pos = 0
    while len(alive) > 1:
        best = max(alive, key=lambda c: float(token_lps[c][pos]) if pos < len(seqs[c]) else -math.inf)
        alive = [c for c in alive if pos < len(seqs[c]) and seqs[c][pos] == seqs[best][pos]]
        pos += 1
    return alive[0]


def trie_greedy(model: AeroActForCausalLM, seqs: Sequence[Sequence[int]], logits: torch.Tensor, cache: Any) -> int:
    """Index of the token sequence greedy decoding restricted to `seqs` picks after `cache`
    (`logits`: the row that predicts their first token): `grammar_greedy`'s pick, for less work.

    Only the choices matter, so only the tokens leading to a branch of their trie are fed, in one
    pass (`_suffix_logprobs` with a probe per branch): a label's tokens after its last branch
    (" units." once the count is chosen) are never run.
    """
    trie = token_trie(seqs)
    probes: list[tuple[int, ...]] = []  # (path to a branch below the root, one of its tokens)
    stack: list[tuple[tuple[int, ...], dict]] = [((), trie)]
    while stack:
        path, node = stack.pop()
        if path and len(node) > 1:
            probes += [(*path, token) for token in node]
        stack += [((*path, token), child) for token, child in node.items()]
    scores = dict(zip(probes, (float(lp[-1]) for lp in _suffix_logprobs(model, cache, probes)))) if probes else {}
    path, node = (), trie
    while node:
        token = next(iter(node)) if len(node) == 1 else max(
            node, key=lambda t: float(logits[t]) if not path else scores[(*path, t)])
        path, node = (*path, token), node[token]
    return [tuple(s) for s in seqs].index(path)


def _suffix_logprobs(model: AeroActForCausalLM, cache, suffixes: Sequence[Sequence[int]]) -> list[torch.Tensor]:
    """Per suffix, log p(s[j] | prompt, s[:j]) for j >= 1, all in one forward pass over `cache`.

    The suffixes' input tokens are packed as a trie (a token shared by several candidates, e.g.
    "move forward" of its 1..3-step labels, is fed once), each seeing the prompt cache and its trie
    ancestors through a 4D attention mask and sitting at its true position (tree attention). That
    avoids repeating the prompt cache per candidate and feeds fewer tokens than a padded batch.
    """
    node_of: dict[tuple[int, ...], int] = {}
    tokens, parents, depths = [], [], []
    for seq in suffixes:
        for j in range(len(seq) - 1):
            key = tuple(seq[: j + 1])
            if key not in node_of:
                node_of[key] = len(tokens)
                tokens.append(seq[j])
                parents.append(node_of.get(key[:-1], -1))
                depths.append(j)
    past, n = cache.get_seq_length(), len(tokens)
    visible = torch.zeros((n, past + n), dtype=torch.bool)
    visible[:, :past] = True
    for i, parent in enumerate(parents):  # parents precede children, so their rows are complete
        if parent >= 0:
            visible[i, past:] = visible[parent, past:]
        visible[i, past + i] = True
    device, dtype = model.device, model.get_input_embeddings().weight.dtype
    # Additive float mask: what both the sdpa and the eager attention paths apply as given.
    mask = torch.zeros(visible.shape, dtype=dtype).masked_fill(~visible, torch.finfo(dtype).min)
    out = model(input_ids=torch.tensor([tokens], device=device), attention_mask=mask[None, None].to(device),
                position_ids=torch.tensor([depths], device=device) + past, cache=cache, use_cache=True)
    logp = torch.log_softmax(out.logits[0].float(), dim=-1)
    rows = [node_of[tuple(seq[:j])] for seq in suffixes for j in range(1, len(seq))]
    targets = [seq[j] for seq in suffixes for j in range(1, len(seq))]
    picked = logp[torch.tensor(rows, device=logp.device), torch.tensor(targets, device=logp.device)]
    return list(torch.split(picked, [len(seq) - 1 for seq in suffixes]))


SELECTIONS = ("greedy", "likelihood")


def generate(model: AeroActForCausalLM, processor: AeroActProcessor, frames: Sequence[np.ndarray],
             instruction: str, max_new_tokens: int = 16, constrained: bool = False,
             space: str = "aerialvln", max_merge: int = 3, caches: DecodeCaches | None = None,
             selection: str = "greedy", previous: Sequence[str] = (), part: int = 0) -> str:
    """The model's action text for the navigation prompt over `frames` (deterministic).

    constrained=False: greedy free decoding (may produce text `parse_action` rejects).
    constrained=True: a text of `action_candidates(space, max_merge)`, chosen by `selection`:
      "greedy" — greedy decoding restricted to the grammar (`trie_greedy`, which picks what
      `grammar_greedy` over all the scores picks): the same text as free decoding whenever that is valid;
      "likelihood" — the candidate with the highest total log-probability. This is biased towards
      labels with few siblings in the trie ("move forward 15 units" shares "move" with five
      labels, each "turn" label with five others split two ways), so it under-predicts turns.
    caches: reuse visual tokens / prompt-prefix KV across calls (same output, less work).
    previous: the merged actions executed so far this episode (for a model trained with them);
    part: the pointer into the instruction's parts (for a model trained with parts, whose grammar
    also holds each label after "Done.").
    """
    if not constrained:
        return greedy_generate(model, processor, frames, instruction, max_new_tokens, caches, previous, part=part)
    if selection not in SELECTIONS:
        raise ValueError(f"selection must be one of {SELECTIONS}, got {selection!r}")
    candidates = action_candidates(space, max_merge)
    if processor.parts:
        candidates += [f"{DONE} {text}" for text in candidates]
    if selection == "likelihood":
        _, token_lps = candidate_token_logprobs(model, processor, frames, instruction, candidates, caches, previous,
                                                part)
        return candidates[int(torch.stack([lp.sum() for lp in token_lps]).argmax())]
    model.eval()
    seqs = [processor.encode_answer(text) for text in candidates]
    with torch.inference_mode():
        shared, logits, cache = _prefill_shared(model, processor, frames, instruction, seqs, caches, previous, part)
        return candidates[trie_greedy(model, [s[shared:] for s in seqs], logits[-1], cache)]
