"""The sight head: its sentences, what it can learn, how a sight checkpoint uses it, its trainer."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from aeroact_ros.policy.sight_head import SightHead, landmark_words, sight_labels
from aeroact_ros.prompts import SIGHT_WHERE, PromptError, parse_sight, sight_sentence, where_words

COLOURS = ["blue", "red"]
KINDS = ["park", "river", "tower"]
METRES = [5, 10, 20, 30]


def test_sight_sentences_are_written_and_read_back():
    assert sight_sentence("the river", "slightly to your left", 60) == "The river is slightly to your left, about 60 metres away."
    assert sight_sentence("The park", "not in view") == "The park is not in view."
    assert sight_sentence("The park", "below you") == "The park is below you."
    for sentence in ("The river is slightly to your left, about 60 metres away.", "The park is below you.",
                     "The tall red tower is not in view."):
        assert sight_sentence(*parse_sight(sentence)) == sentence
    for other in ("The next action is stop.", "The park is below you, about 5 metres away.",
                  "The park is straight ahead.", "The park is behind you, about 5 metres away."):
        assert parse_sight(other) is None
    with pytest.raises(PromptError, match="not 'behind you'"):
        sight_sentence("The park", "behind you", 5)


def test_the_simulator_places_landmarks_in_the_heads_words():
    assert {where_words(b) for b in (None, 0.0, 10.0, -10.0, 40.0, -40.0)} | {"below you"} == set(SIGHT_WHERE)


def test_a_landmark_name_is_a_colour_and_a_kind():
    assert landmark_words("The tall red tower", COLOURS) == ("red", "tower")
    assert landmark_words("The bridge over the river", COLOURS) == ("none", "bridge over the river")
    head = SightHead(8, 4, COLOURS, KINDS, METRES)
    assert head.ids("The blue park") == (1, 0) and head.ids("The tower") == (0, 2)
    assert head.ids("The stadium") is None and head.ids("The green tower") is None  # words it never saw
    assert sight_labels("The red tower is to your right, about 20 metres away.", head) == (2, 2, 5, 2)
    assert sight_labels("The river is not in view.", head) == (0, 1, 0, -1)
    assert sight_labels("The stadium is not in view.", head) is None


def synthetic(n: int, code: np.ndarray, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """2 x 3 patch grids of noise; a landmark's `code` (per colour and kind) in one column, or in
    none: the place is the column (left / ahead / right) or "not in view"; the distance is in the
    code's size."""
    tokens = rng.normal(scale=0.3, size=(n, 6, 8)).astype(np.float32)
    labels = np.zeros((n, 4), np.int64)
    for i in range(n):
        c, k, col, m = rng.integers(3), rng.integers(3), rng.integers(-1, 3), rng.integers(len(METRES))
        if col >= 0:
            tokens[i, [col, 3 + col]] += code[c, k] * (1 + m)
        where = ("not in view", "to your left", "straight ahead", "to your right")[col + 1]
        labels[i] = c, k, SIGHT_WHERE.index(where), m if col >= 0 else -1
    return torch.from_numpy(tokens), torch.from_numpy(labels)


def test_the_head_learns_where_a_named_landmark_lies_among_the_patches():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    head = SightHead(8, 6, COLOURS, KINDS, METRES, width=32)
    code = rng.normal(size=(len(COLOURS) + 1, len(KINDS), 8)).astype(np.float32)
    tokens, labels = synthetic(2000, code, rng)
    opt = torch.optim.Adam(head.parameters(), 3e-3)
    xent = torch.nn.CrossEntropyLoss(ignore_index=-1)
    for _ in range(300):
        where, distance = head(tokens, labels[:, 0], labels[:, 1])
        loss = xent(where, labels[:, 2]) + xent(distance, labels[:, 3])
        opt.zero_grad()
        loss.backward()
        opt.step()
    test_tokens, test_labels = synthetic(500, code, rng)
    with torch.no_grad():
        where, _ = head(test_tokens, test_labels[:, 0], test_labels[:, 1])
    assert (where.argmax(-1) == test_labels[:, 2]).float().mean() > 0.9  # chance: 0.25


def test_the_names_an_answer_may_open_with_are_the_instructions_landmarks_the_head_knows():
    head = SightHead(8, 6, COLOURS, KINDS, METRES)
    said = "Take off, pass the tall red tower and The Blue park, then the green tower, the river and the park again."
    # "the green tower": a colour this head never saw, so it cannot place it
    assert head.names_in(said) == ["The tall red tower", "The blue park", "The river", "The park"]
    assert head.names_in("Fly to the stadium, then land.") == []
    # Without the article, as AerialVLN's annotators write ("proceed towards yellow building").
    assert head.names_in("turn right and proceed towards red tower, then stop at river.") == ["The red tower", "The river"]
    assert head.names_in("the parking lot, then the park") == head.names_in("parking lot, then park")


def test_a_saved_head_loads_and_writes_a_sentence(tmp_path):
    head = SightHead(8, 6, COLOURS, KINDS, METRES).eval()
    head.save(tmp_path)
    loaded = SightHead.load(tmp_path)
    tokens = torch.randn(6, 8)
    said = loaded.read(tokens, "The tall red tower")
    assert said == head.read(tokens, "The tall red tower") and parse_sight(said)[0] == "The tall red tower"
    assert loaded.read(tokens, "The stadium") is None
    assert SightHead.load(tmp_path / "nothing") is None


ANSWER = "The park is not in view. The next action is ascend 2 units."
PLACED = "The park is straight ahead, about 30 metres away."
RIVER = "The river is to your left, about 10 metres away."
FITTED = "Turn left to face the park."


def test_placed_decoding_hands_the_place_to_the_reader_once_the_landmark_is_named(tmp_path):
    from tiny_model import fitted_model

    from aeroact_ros.policy import AeroActPolicy
    from aeroact_ros.policy.decoding import action_candidates, greedy_generate, placed_generate

    model, proc, frames = fitted_model({FITTED: ANSWER}, sight=True)
    assert greedy_generate(model, proc, frames, FITTED, 40) == ANSWER
    names = []
    said = placed_generate(model, proc, frames, FITTED, lambda name: names.append(name) or PLACED, 40)
    # the same as decoding with the reader's sentence forced from the start, in one pass
    assert names == ["The park"] and said == greedy_generate(model, proc, frames, FITTED, 20, answer_prefix=PLACED)
    assert placed_generate(model, proc, frames, FITTED, lambda name: None, 40) == ANSWER  # cannot place it: its own
    # After the sentence, constrained to action texts: free decoding's own when it is one of them
    # (the fitted model's is), else the one greedy decoding restricted to them picks.
    labels = action_candidates()
    assert said.removeprefix(PLACED).strip() in labels
    assert placed_generate(model, proc, frames, FITTED, lambda name: PLACED, 40, candidates=labels) == said
    others = [text for text in labels if text != said.removeprefix(PLACED).strip()]
    forced = placed_generate(model, proc, frames, FITTED, lambda name: PLACED, 40, candidates=others)
    assert forced.startswith(PLACED + " ") and forced.removeprefix(PLACED + " ") in others
    # Its opening picked among names too: its own when it is one of them, else one of them (placed).
    both = ["The river is", "The park is", "Done. The park is"]
    assert placed_generate(model, proc, frames, FITTED, lambda name: PLACED, 40, candidates=labels,
                           openings=both) == said
    names.clear()
    river = placed_generate(model, proc, frames, FITTED, lambda name: names.append(name) or RIVER, 40,
                            candidates=labels, openings=["The river is", "Done. The river is"])
    assert names == ["The river"] and river.removeprefix("Done. ").startswith(RIVER + " ")
    assert river.removeprefix("Done. ").removeprefix(RIVER + " ") in labels
    assert placed_generate(model, proc, frames, FITTED, lambda name: None, 40, openings=["The river is"]).startswith(
        "The river is")  # a name the reader cannot place: the model writes on free

    # A checkpoint with a head saved beside it decodes so, the head reading the current frame.
    model.save_pretrained(tmp_path)
    proc.save_pretrained(tmp_path)
    vision = model.config.vision_config
    patches = (vision.image_size // vision.patch_size) ** 2
    SightHead(vision.hidden_size, patches, COLOURS, KINDS, METRES).save(tmp_path)
    read = []
    for cache in (True, False):  # the head reads the tower's patches the visual cache kept, or computes them
        policy = AeroActPolicy(tmp_path, cache=cache)
        policy.sight_head.read = lambda tokens, name: read.append(tokens) or PLACED
        assert policy.decide(frames, FITTED) == said
    assert [tuple(t.shape) for t in read] == [(patches, vision.hidden_size)] * 2 and torch.allclose(*read, atol=1e-5)
    assert AeroActPolicy(tmp_path, sight_head=False).decide(frames, FITTED) == ANSWER

    # The openings are the names the head can place of what the answer's sight is about: a parts
    # model's part flown, and after "Done." the next (the parts its prompt quotes).
    task = "Take off and climb 10 metres. Fly to the red tower. Then pass the river. Land in the blue park."
    assert policy._grammar(task, 0)[1] == ["The red tower is", "The river is", "The blue park is"]  # no name: all
    policy.processor.parts = True
    actions, openings = policy._grammar(task, 1)
    assert actions == labels and openings == ["The red tower is", "The river is", "Done. The blue park is"]
    assert policy._grammar(task, 0)[1] == ["The red tower is", "The river is", "The blue park is",
                                           "Done. The red tower is", "Done. The river is"]
    assert policy._grammar(task, 2)[1] == ["The blue park is"]  # the last part: no "Done." to open with
    # A climb-note checkpoint's reader: the sight may be followed by its note of the part flown.
    policy.note_reader = type("Reader", (), {"read": lambda self, text: "Up 10 m." if "climb" in text else ""})()
    assert policy._grammar(task, 0)[0] == [*labels, *(f"Up 10 m. {a}" for a in labels)]
    assert policy._grammar(task, 1)[0] == labels
    assert AeroActPolicy(tmp_path, constrained=False)._grammar(task, 1) == ([], [])


def test_a_head_trains_on_an_exports_sights_and_is_saved_beside_the_checkpoint(tmp_path):
    from tiny_model import tiny_model

    from aeroact_ros.policy import AeroActPolicy
    from aeroact_ros.training.sight_head import main
    from sim_bridge.export import export

    data, flights = tmp_path / "export", tmp_path / "export-recovery"
    export("train", 3, data, seed=0, image_size=32, progress=False)
    export("train", 3, flights, seed=0, image_size=32, progress=False, recovery=1)  # off-route frames too
    model, proc = tiny_model("Turn left to face the park.", 0)
    model.save_pretrained(tmp_path / "ckpt")
    proc.sight = True
    proc.save_pretrained(tmp_path / "ckpt")
    (tmp_path / "ckpt" / "PROVENANCE.json").write_text(json.dumps({"steps": 7}))
    assert main(["--policy", str(tmp_path / "ckpt"), "--data", str(data), str(flights), "--steps", "20"]) == 0
    head = AeroActPolicy(tmp_path / "ckpt").sight_head
    assert head is not None and "river" in head.kinds and head.metres == sorted(head.metres)
    provenance = json.loads((tmp_path / "ckpt" / "PROVENANCE.json").read_text())
    assert provenance["steps"] == 7 and provenance["sight_head"]["steps"] == 20
    assert provenance["sight_head"]["data_dir"] == f"{data} {flights}"
    assert set(provenance["sight_head"]["held_out"]) == {"place", "distance", "sentence"}

    # The sight teacher can read its frames with that head (`aeroact-eval --teacher-sight`).
    from aeroact_ros.training.evaluate import EvalConfig, EvalError, evaluate, head_reader, policy_factory

    read = head_reader(str(tmp_path / "ckpt"))
    assert read(np.zeros((32, 32, 3), np.uint8), "the river").startswith("The river is ")
    cfg = EvalConfig(split="val_seen", episodes=1, seed=0, image_size=32, max_steps=30,
                     teacher_sight=str(tmp_path / "ckpt"))
    assert evaluate("sight-teacher", cfg, tmp_path / "taught")["episodes"] == 1
    with pytest.raises(EvalError, match="teacher-sight"):
        policy_factory("random", cfg)
    model.save_pretrained(tmp_path / "bare")
    proc.save_pretrained(tmp_path / "bare")
    with pytest.raises(EvalError, match="no sight head"):
        head_reader(str(tmp_path / "bare"))


def test_a_head_also_trains_on_the_states_a_learner_flew(tmp_path):
    """A DAgger collection (frames + dagger.json, as `collect_round` writes one) adds each decision's
    own frame with the true sight its relabel read there."""
    import shutil

    from tiny_model import tiny_model

    from aeroact_ros.training.dagger import DAGGER_FILE
    from aeroact_ros.training.sight_head import frame_sights, main
    from sim_bridge.export import FRAME_DIR, export, frame_name, load_dataset

    data = tmp_path / "export"
    export("train", 2, data, seed=0, image_size=32, progress=False)
    demo = load_dataset(data, "train")[0]
    collection = tmp_path / "work" / "dagger-1"
    (collection / "dagger1-e" / FRAME_DIR).mkdir(parents=True)
    for i in range(3):
        shutil.copy(demo.frames[i], collection / "dagger1-e" / FRAME_DIR / frame_name(i))
    said = ["The river is not in view.", "The river is to your left, about 60 metres away.", ""]
    decisions = [{"frames": list(range(i + 1)), "label": "The next action is turn left 15 degrees.", "previous": [],
                  "part": 0, "starts": [], "sight": s, "done": False} for i, s in enumerate(said)]
    (collection / DAGGER_FILE).write_text(json.dumps({"summary": {}, "episodes": [
        {"episode_id": "dagger1-e", "instruction": "Fly to the river.", "frames": 3, "decisions": decisions}]}))

    records, sights = frame_sights([data], [collection])
    assert [r.episode_id for r in records][-1] == "dagger1-e"
    # The decision's own frame is its last; a decision without a sight (an expert relabel) adds none.
    assert sights[("dagger1-e", 0)] == said[0] and sights[("dagger1-e", 1)] == said[1]
    assert ("dagger1-e", 2) not in sights and sights[(demo.episode_id, 0)] == demo.sights[0]
    with pytest.raises(FileNotFoundError, match="work_dir/dagger-<r>"):
        frame_sights([data], [tmp_path / "work"])

    model, proc = tiny_model("Turn left to face the park.", 0)
    model.save_pretrained(tmp_path / "ckpt")
    proc.sight = True
    proc.save_pretrained(tmp_path / "ckpt")
    (tmp_path / "ckpt" / "PROVENANCE.json").write_text(json.dumps({"steps": 7}))
    assert main(["--policy", str(tmp_path / "ckpt"), "--data", str(data), "--dagger", str(collection),
                 "--steps", "10", "--width", "16"]) == 0
    head = SightHead.load(tmp_path / "ckpt")
    assert head.dims["width"] == 16
    entry = json.loads((tmp_path / "ckpt" / "PROVENANCE.json").read_text())["sight_head"]
    assert entry["dagger_dirs"] == str(collection) and entry["width"] == 16
