"""sim_bridge.world: determinism, content, splits, queries and JSON round trip."""
import numpy as np
import pytest

from sim_bridge.world import PALETTE, Box, Patch, Scene, WorldError, generate_scene, scene_seeds


@pytest.fixture(scope="module")
def scene() -> Scene:
    return generate_scene(3)


def test_seed_determines_scene():
    assert generate_scene(5).to_json() == generate_scene(5).to_json()
    assert generate_scene(5).to_json() != generate_scene(6).to_json()


@pytest.mark.parametrize("seed", scene_seeds("train") + scene_seeds("val_unseen"))
def test_city_content(seed):
    s = generate_scene(seed)
    buildings = [b for b in s.boxes if b.kind == "building"]
    assert len(buildings) >= 60
    assert all(5.0 <= b.z_max <= 80.0 for b in buildings)
    assert len({b.color for b in buildings}) >= 6
    assert len({(round(b.size[0]), round(b.size[1])) for b in buildings}) > 20  # varied footprints
    kinds = {lm.kind for lm in s.landmarks}
    assert {"tower", "bridge", "river", "park", "parking_lot", "water_tank", "stadium"} <= kinds
    assert {p.kind for p in s.patches} >= {"road", "grass", "water", "parking", "park"}
    for lm in s.landmarks:
        assert lm.name.startswith("the ")
        for i in lm.box_ids:
            assert s.boxes[i].color in PALETTE


def test_bridge_and_water_tank_can_be_flown_under(scene):
    bridge = scene.boxes[scene.landmark("the bridge over the river").box_ids[0]]
    assert bridge.z_min > 3.0
    x, y = bridge.center
    assert not scene.collides((x, y, bridge.z_min / 2), radius=1.0)
    assert scene.collides((x, y, (bridge.z_min + bridge.z_max) / 2), radius=1.0)
    assert scene.height_at(x, y) == pytest.approx(bridge.z_max)
    tank = next(lm for lm in scene.landmarks if lm.kind == "water_tank")
    body = scene.boxes[tank.box_ids[0]]
    assert body.z_min > 10 and len(tank.box_ids) == 5  # body on four legs
    assert not scene.collides((*body.center, body.z_min - 3), radius=1.0)


def test_collides_and_height_at(scene):
    b = max((b for b in scene.boxes if b.kind == "building"), key=lambda b: b.z_max)
    x, y = b.center
    assert scene.collides((x, y, b.z_max - 1), 0.5)
    assert not scene.collides((x, y, b.z_max + 2), 1.0)
    assert scene.collides((x, y, b.z_max + 0.5), 1.0)  # within the radius of the roof
    assert scene.height_at(x, y) == pytest.approx(b.z_max)
    assert scene.collides((x, y, 0.3), 0.5)  # ground
    assert not scene.collides((1e4, 1e4, 50.0), 1.0)  # out of extent is not a collision
    assert scene.height_at(1e4, 1e4) == 0.0
    # agrees with the per-box definition
    rng = np.random.default_rng(0)
    for p in rng.uniform((-200, -200, 1), (200, 200, 90), size=(200, 3)):
        assert scene.collides(p, 0.0) == any(bx.contains(*p) for bx in scene.boxes)


def test_segment_collides(scene):
    b = next(b for b in scene.boxes if b.kind == "building")
    x, y = b.center
    z = b.z_max / 2
    assert scene.segment_collides((x - 100, y, z), (x + 100, y, z), 1.0)
    assert not scene.segment_collides((x, y, 130), (x + 10, y, 130), 1.0)


def test_json_round_trip(scene, tmp_path):
    path = tmp_path / "scene.json"
    scene.save(path)
    loaded = Scene.load(path)
    assert loaded.to_json() == scene.to_json()
    assert loaded.boxes == scene.boxes and loaded.landmarks == scene.landmarks


def test_splits():
    train, seen, unseen = scene_seeds("train"), scene_seeds("val_seen"), scene_seeds("val_unseen")
    assert len(train) >= 16 and seen == train
    assert unseen and not set(unseen) & set(train)
    with pytest.raises(WorldError):
        scene_seeds("test")


def test_bad_input_is_rejected(tmp_path):
    with pytest.raises(WorldError):
        generate_scene("3")
    with pytest.raises(WorldError):
        Box((0, 0), (0, 1), 0, 1, "red", "building")
    with pytest.raises(WorldError):
        Box((0, 0), (1, 1), 0, 1, "magenta", "building")
    with pytest.raises(WorldError):
        Patch("lava", 0, 0, 1, 1)
    with pytest.raises(WorldError):
        Scene.from_json({"seed": 1})
    bad = tmp_path / "bad.json"
    bad.write_text("{nope")
    with pytest.raises(WorldError):
        Scene.load(bad)
