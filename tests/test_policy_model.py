"""AeroAct model pieces: STC (Eq. 2), tokenizer, processor, model forward and checkpoint round trip."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from transformers import AutoModelForCausalLM

from aeroact_ros.actions import action_text
from aeroact_ros.policy.configuration import config_for_tokenizer, make_config
from aeroact_ros.policy.modeling import (
    AeroActForCausalLM,
    ImageTokenMismatch,
    count_parameters,
    spatial_token_compression,
)
from aeroact_ros.policy.processing import IGNORE_INDEX, AeroActProcessor, FrameError
from aeroact_ros.prompts import PromptError
from aeroact_ros.policy.tokenizer import build_tokenizer
from aeroact_ros.prompts import IMAGE_TOKEN, navigation_prompt

torch.set_num_threads(1)
INSTRUCTION = "fly past the tall red tower and stop above the park"


def corpus() -> list[str]:
    answers = [action_text(n, c) for n in ("forward", "turn_left", "turn_right", "ascend") for c in (1, 2, 3)]
    return [navigation_prompt(INSTRUCTION, k) for k in (1, 3, 8)] + answers * 4


@pytest.fixture(scope="module")
def tiny():
    torch.manual_seed(0)
    tok = build_tokenizer(corpus(), vocab_size=400)
    config = config_for_tokenizer(tok, "tiny")
    return AeroActForCausalLM(config).eval(), AeroActProcessor.for_config(tok, config)


def frames(k: int, seed: int = 0, size: int = 64) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for _ in range(k)]


def test_stc_concatenates_grid_cells_row_major():
    # 2x2 map of 1-channel tokens [0,1;2,3] with g=2 -> one token [0,1,2,3].
    out = spatial_token_compression(torch.arange(4.0).reshape(1, 4, 1), (2, 2), 2)
    assert out.tolist() == [[[0.0, 1.0, 2.0, 3.0]]]


def test_stc_zero_pads_indivisible_maps():
    x = torch.randn(2, 9, 5)  # 3x3 map
    out = spatial_token_compression(x, (3, 3), 2)
    assert out.shape == (2, 4, 20)
    # bottom-right cell holds token (2,2) then three padding tokens.
    assert torch.equal(out[:, 3, :5], x[:, 8])
    assert torch.count_nonzero(out[:, 3, 5:]) == 0
    with pytest.raises(ValueError):
        spatial_token_compression(x, (2, 4), 2)


def test_tokenizer_numbers_and_image_token(tmp_path):
    tok = build_tokenizer(corpus(), vocab_size=400)
    text = "The next action is move forward 15 units."
    tokens = tok.convert_ids_to_tokens(tok(text, add_special_tokens=False)["input_ids"])
    assert "Ġ15" in tokens  # the number is one token, not glued to a word
    assert tok.decode(tok(text)["input_ids"]) == text
    assert tok(IMAGE_TOKEN * 3, add_special_tokens=False)["input_ids"] == [tok.convert_tokens_to_ids(IMAGE_TOKEN)] * 3
    assert tok.decode(tok("move 123 units")["input_ids"]) == "move 123 units"  # unseen numbers still round-trip
    tok.save_pretrained(tmp_path)
    assert (tmp_path / "tokenizer.json").is_file()


def test_processor_expands_images_and_masks_prompt(tiny):
    _, proc = tiny
    prompt = navigation_prompt(INSTRUCTION, 3)
    answer = action_text("forward", 3)
    sample = proc(prompt, frames(3), answer=answer)
    ids, labels = sample["input_ids"], sample["labels"]
    assert proc.tokens_per_image == 4
    assert int((ids == proc.image_token_id).sum()) == 3 * 4
    assert sample["pixel_values"].shape == (3, 3, 48, 48)
    supervised = labels[labels != IGNORE_INDEX].tolist()
    assert supervised == proc.encode_answer(answer) and supervised[-1] == proc.tokenizer.eos_token_id
    assert proc.tokenizer.decode(supervised, skip_special_tokens=True) == answer
    with pytest.raises(PromptError):
        proc(prompt, frames(2))
    with pytest.raises(FrameError):
        proc(prompt, [np.zeros((8, 8), np.uint8)] * 3)
    with pytest.raises(FrameError):
        proc(prompt, [np.zeros((8, 8, 3), np.float32)] * 3)


def test_batched_forward_with_image_mask_matches_single(tiny):
    model, proc = tiny
    samples = [proc(navigation_prompt(INSTRUCTION, k), frames(k, seed=k), action_text("ascend", 2)) for k in (1, 3)]
    batch = proc.collate(samples)
    assert batch["pixel_values"].shape == (2, 3, 3, 48, 48) and batch["image_mask"].tolist()[0] == [True, False, False]
    with torch.no_grad():
        out = model(**batch)
        assert torch.isfinite(out.loss)
        for i, s in enumerate(samples):
            single = model(input_ids=s["input_ids"][None], pixel_values=s["pixel_values"][None]).logits[0]
            n = s["input_ids"].shape[0]
            torch.testing.assert_close(out.logits[i, :n], single, atol=1e-5, rtol=1e-4)


def test_forward_rejects_placeholder_mismatch(tiny):
    model, proc = tiny
    s = proc(navigation_prompt(INSTRUCTION, 2), frames(2))
    with pytest.raises(ImageTokenMismatch):
        model(input_ids=s["input_ids"][None], pixel_values=s["pixel_values"][None, :1])
    with pytest.raises(ImageTokenMismatch):
        model(input_ids=s["input_ids"][None])


def test_save_load_round_trip_identical_logits(tiny, tmp_path):
    model, proc = tiny
    s = proc(navigation_prompt(INSTRUCTION, 2), frames(2))
    model.save_pretrained(tmp_path)
    proc.save_pretrained(tmp_path)
    assert (tmp_path / "model.safetensors").is_file() and (tmp_path / "tokenizer.json").is_file()
    loaded = AutoModelForCausalLM.from_pretrained(tmp_path).eval()
    proc2 = AeroActProcessor.from_pretrained(tmp_path)
    assert isinstance(loaded, AeroActForCausalLM) and proc2.tokens_per_image == proc.tokens_per_image
    s2 = proc2(navigation_prompt(INSTRUCTION, 2), frames(2))
    assert torch.equal(s2["input_ids"], s["input_ids"])
    with torch.no_grad():
        a = model(input_ids=s["input_ids"][None], pixel_values=s["pixel_values"][None]).logits
        b = loaded(input_ids=s2["input_ids"][None], pixel_values=s2["pixel_values"][None]).logits
    assert torch.equal(a, b)


def test_image_positions_tell_the_slots_apart(tiny, tmp_path):
    model, _ = tiny
    config = make_config("tiny", vocab_size=model.config.text_config.vocab_size, image_positions=True)
    with_pos = AeroActForCausalLM(config).eval()
    missing, unexpected = with_pos.load_state_dict(model.state_dict(), strict=False)
    assert missing == ["image_positions"] and not unexpected
    pixels = torch.randn(2, 3, 48, 48)
    with torch.no_grad():
        base = model.encode_images(pixels)
        # Each slot gets its own vector, the same in every frame.
        assert torch.allclose(with_pos.encode_images(pixels) - base, with_pos.image_positions.expand(2, -1, -1), atol=1e-6)
    with_pos.save_pretrained(tmp_path)
    loaded = AeroActForCausalLM.from_pretrained(tmp_path)
    assert loaded.config.image_positions and torch.equal(loaded.image_positions, with_pos.image_positions)
    assert model.image_positions is None and not model.config.image_positions  # off by default


def test_a_sight_or_climb_note_checkpoint_decodes_free_with_room_for_its_words(tiny, tmp_path, monkeypatch):
    from aeroact_ros.policy import NOTE_TOKENS, SIGHT_TOKENS, AeroActPolicy
    from aeroact_ros.policy import decoding

    model, proc = tiny
    model.save_pretrained(tmp_path)
    proc.sight = True
    try:
        proc.save_pretrained(tmp_path)
    finally:
        proc.sight = False
    assert AeroActProcessor.from_pretrained(tmp_path).sight
    calls = []
    monkeypatch.setattr(decoding, "generate", lambda *a, **k: calls.append((a[4], k["constrained"])) or "x")
    AeroActPolicy(tmp_path, max_new_tokens=16).decide(frames(2), INSTRUCTION)
    assert calls == [(16 + SIGHT_TOKENS, False)]  # the grammar holds actions, not sights
    proc.climb_note = "height"
    try:
        proc.save_pretrained(tmp_path)
    finally:
        proc.climb_note = ""
    assert AeroActProcessor.from_pretrained(tmp_path).climb_note == "height"
    AeroActPolicy(tmp_path, max_new_tokens=16).decide(frames(2), INSTRUCTION)
    assert calls[-1] == (16 + NOTE_TOKENS, False)  # nor climb notes


def test_preset_sizes():
    embedded = make_config("embedded")
    assert embedded.tokens_per_image == 9  # 96 px / patch 16 = 6x6 -> STC g=2 -> 3x3
    assert 5e6 < count_parameters(embedded) < 20e6
    assert 1.5e9 < count_parameters(make_config("paper-2b")) < 2.5e9  # NVILA-lite-2B scale, on meta
    with pytest.raises(KeyError):
        make_config("huge")


def test_a_parts_checkpoint_keeps_its_pointer_and_its_grammar_holds_done(tiny, tmp_path, monkeypatch):
    from aeroact_ros.policy import AeroActPolicy
    from aeroact_ros.policy import decoding
    from aeroact_ros.policy.decoding import action_candidates

    model, proc = tiny
    model.save_pretrained(tmp_path)
    proc.parts, proc.action_history = True, 6
    try:
        proc.save_pretrained(tmp_path)
    finally:
        proc.parts, proc.action_history = False, None
    loaded = AeroActProcessor.from_pretrained(tmp_path)
    assert loaded.parts
    text = "Climb about 10 metres. Turn left to face the park. Stop above the park."
    assert 'task is: "Turn left to face the park.". Then: "Stop above the park."' in loaded.navigation_prompt(text, 2, [], 1)
    # the real constrained decoding: an action label, or one after "Done."
    said = AeroActPolicy(tmp_path).decide(frames(2), text)
    assert said in action_candidates() + [f"Done. {c}" for c in action_candidates()]

    replies = iter(["Done. The next action is ascend 6 units.", "The next action is turn left 15 degrees.",
                    "Done. The next action is turn left 15 degrees.", "The next action is turn left 15 degrees.",
                    "The next action is stop.", "Done. The next action is stop.", "The next action is stop."])
    parts = []
    monkeypatch.setattr(decoding, "generate", lambda *a, **k: parts.append(k["part"]) or next(replies))
    policy = AeroActPolicy(tmp_path)
    a, b = "The next action is ascend 6 units.", "The next action is turn left 15 degrees."
    policy.decide(frames(2), text, [])          # says "Done." at the first step
    policy.decide(frames(2), text, [a])         # so the next decision is told part 1; no "Done."
    policy.decide(frames(2), text, [a, b])      # "Done." (then refused: the loop retries the same step)
    policy.decide(frames(2), text, [a, b])      # the retry is told part 1 again and says nothing
    policy.decide(frames(2), text, [a, b, b])   # still part 1
    policy.decide(frames(2), text, [a, b, b], part=0)  # told a part: no tracking
    policy.reset()
    policy.decide(frames(2), text, [a, b, b, b])  # a new episode starts at part 0
    assert parts == [0, 1, 1, 1, 1, 0, 0]

    # A part-odometry checkpoint is given its history with the actions that began a part marked,
    # as training marks them (its prompt then counts the climb since that part began).
    seen = []
    replies = iter(["Done. The next action is ascend 6 units.", "The next action is turn left 15 degrees."])
    monkeypatch.setattr(decoding, "generate", lambda *a, **k: seen.append(k["previous"]) or next(replies))
    policy.processor.part_odometry = True
    policy.reset()
    policy.decide(frames(2), text, [])
    policy.decide(frames(2), text, [a])
    assert seen == [[], ["Done. " + a]]
    assert "Climbed 6 m, 6 m of it in this part" in policy.processor.navigation_prompt(text, 2, seen[1], 1)


def test_a_height_gap_checkpoint_flies_no_climb_past_the_parts_stated_height(tiny, tmp_path, monkeypatch):
    from aeroact_ros.policy import AeroActPolicy
    from aeroact_ros.policy import decoding

    model, proc = tiny
    model.save_pretrained(tmp_path)
    proc.parts, proc.action_history, proc.part_odometry, proc.takeoff_height = True, 6, True, 1.5
    try:
        proc.save_pretrained(tmp_path)
    finally:
        proc.parts, proc.action_history, proc.part_odometry, proc.takeoff_height = False, None, False, None
    text = "Take off and climb about 10 metres. Turn left to face the park. Descend about 4 metres and stop."
    up6, up4, down6 = (f"The next action is {a} units." for a in ("ascend 6", "ascend 4", "descend 6"))
    sight = "The park is not in view. "
    cases = [  # (part, executed, the model's answer, flown): no climb past the gap its prompt states
        (0, [], up6, up6),                          # 10 m to climb
        (0, [up6], sight + up6, sight + up4),       # 4 m to climb: cut, the sight kept
        (0, [up6, up4], up6, up6),                  # at its height: a climb it chose stands
        (0, [up6], down6, down6),                   # a move the other way stands
        (0, [up6, up4], "Done. " + down6, "Done. " + down6),  # it begins part 1, which states no height
        (1, [up6, up4], "Done. " + down6, "Done. The next action is descend 4 units."),  # part 2: 4 m down
    ]
    replies = iter(answer for _, _, answer, _ in cases)
    monkeypatch.setattr(decoding, "generate", lambda *a, **k: next(replies))
    policy = AeroActPolicy(tmp_path)
    assert [policy.decide(frames(2), text, executed, part) for part, executed, _, _ in cases] == \
        [flown for _, _, _, flown in cases]
    assert policy.climbs_capped == 2
    replies = iter([sight + up6])
    policy.height_cap = False
    assert policy.decide(frames(2), text, [up6], part=0) == sight + up6 and policy.climbs_capped == 2


def test_a_sight_checkpoint_told_its_sight_says_its_done_first_and_writes_the_action_after(tiny, tmp_path, monkeypatch):
    from aeroact_ros.policy import AeroActPolicy
    from aeroact_ros.policy import decoding

    model, proc = tiny
    model.save_pretrained(tmp_path)
    proc.parts, proc.sight, proc.action_history = True, True, 6
    try:
        proc.save_pretrained(tmp_path)
    finally:
        proc.parts, proc.sight, proc.action_history = False, False, None
    text = "Climb about 10 metres. Turn left to face the park. Stop above the park."

    def sight(part):
        return f"Part {part} is straight ahead, about 30 metres away."

    said = AeroActPolicy(tmp_path).decide(frames(2), text, told_sight=sight)  # the real decoder
    assert said.startswith(sight(0)) or said.startswith(f"Done. {sight(1)}")

    calls = []
    first_words = iter(["Done.", "The", "Done.", "Done."])

    def fake(model, processor, frames, instruction, max_new_tokens=16, caches=None, previous=(), answer_prefix="",
             part=0):
        calls.append((len(previous), part, answer_prefix))
        return answer_prefix + " The next action is ascend 2 units." if answer_prefix else next(first_words)

    monkeypatch.setattr(decoding, "greedy_generate", fake)
    policy = AeroActPolicy(tmp_path)
    a = "The next action is ascend 2 units."
    assert policy.decide(frames(2), text, [], told_sight=sight) == f"Done. {sight(1)} {a}"
    policy.decide(frames(2), text, [a], told_sight=sight)  # part 1 now; no "Done."
    policy.decide(frames(2), text, [a, a], told_sight=sight)  # "Done.": told the last part's sight
    policy.decide(frames(2), text, [a, a, a], told_sight=sight)  # "Done." at the last part: it stays there
    assert calls == [(0, 0, ""), (0, 0, f"Done. {sight(1)}"), (1, 1, ""), (1, 1, sight(1)),
                     (2, 1, ""), (2, 1, f"Done. {sight(2)}"), (3, 2, ""), (3, 2, f"Done. {sight(2)}")]
    proc.save_pretrained(tmp_path)  # no sights
    with pytest.raises(ValueError, match="trained with data.sight"):
        AeroActPolicy(tmp_path).decide(frames(2), text, told_sight=sight)
