"""The climb-note reader: it copies the height a text states, also one it never saw."""
from __future__ import annotations

import random

from aeroact_ros.policy.note_reader import NoteReader
from aeroact_ros.training.dataset import climb_note
from aeroact_ros.training.note_reader import fit_reader
from sim_bridge.instructions import TEMPLATES


def texts(heights: list[int], n: int, seed: int) -> list[str]:
    """Sub-instructions as our generator phrases them: a climb clause (or none) and a stop clause
    with another number in it."""
    rng = random.Random(seed)
    out = []
    for _ in range(n):
        kind = rng.choice(["climb_by", "climb_to", "descend", None])
        climb = rng.choice(TEMPLATES[kind]).format(h=rng.choice(heights)) + ", then " if kind else ""
        stop = rng.choice(TEMPLATES["approach"]).format(y="the red tower", gap=rng.choice([10, 20, 30]),
                                                        d=rng.choice([40, 50, 60]))
        out.append((climb + stop + ".").capitalize())
    return out


def test_the_reader_copies_the_stated_height_and_ignores_the_other_numbers(tmp_path):
    reader = fit_reader(texts([10, 15, 20, 25], 600, 0), epochs=3)
    unseen = texts([35, 45], 100, 1)  # heights it never saw
    assert sum(bool(climb_note(t, "height")) for t in unseen) >= 60  # most state a height (the rest none)
    right = sum(reader.read(t) == climb_note(t, "height") for t in unseen)
    assert right >= 90, [(t, reader.read(t)) for t in unseen if reader.read(t) != climb_note(t, "height")][:5]
    assert reader.read("Fly towards the red tower and stop about 20 metres before it.") == ""
    reader.save(tmp_path)
    loaded = NoteReader.load(tmp_path)
    assert all(loaded.read(t) == reader.read(t) for t in unseen[:20])
    assert NoteReader.load(tmp_path / "nothing") is None


def test_a_reader_trains_on_an_export_and_a_climb_note_checkpoint_loads_it(tmp_path):
    import json

    from tiny_model import tiny_model

    from aeroact_ros.policy import AeroActPolicy
    from aeroact_ros.training.note_reader import main
    from sim_bridge.export import export

    data = tmp_path / "export"
    export("train", 12, data, seed=0, image_size=32, progress=False)
    model, proc = tiny_model("Climb about 10 metres.", 0)
    model.save_pretrained(tmp_path / "ckpt")
    proc.climb_note = "height"
    proc.save_pretrained(tmp_path / "ckpt")
    assert main(["--policy", str(tmp_path / "ckpt"), "--data", str(data), "--epochs", "2"]) == 0
    figures = json.loads((tmp_path / "ckpt" / "PROVENANCE.json").read_text())["note_reader"]
    assert figures["texts"] + figures["held_out_texts"] >= 12 and 0 <= figures["held_out"] <= 100
    assert AeroActPolicy(tmp_path / "ckpt").note_reader is not None
    proc.climb_note = ""
    proc.save_pretrained(tmp_path / "ckpt")
    assert AeroActPolicy(tmp_path / "ckpt").note_reader is None  # not a climb-note checkpoint: unused
