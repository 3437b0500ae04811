"""Dense vision pre-training: patch targets from the renderer's layers, and a tower that learns them."""
from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from aeroact_ros.training.vision_pretrain import (
    COLOURS,
    MAX_DEPTH,
    SURFACES,
    VisionConfig,
    VisionPretrainError,
    patch_targets,
    pretrain_tower,
    render_dense_set,
)
from sim_bridge.render import Camera, Renderer
from sim_bridge.world import Box, Landmark, Patch, Scene

torch.set_num_threads(1)


def _names(fractions: np.ndarray, vocab: tuple[str, ...]) -> np.ndarray:
    return np.array(vocab)[fractions.argmax(1)].reshape(4, 4)


def test_patch_targets_follow_the_geometry():
    # Looking east from 10 m: a wide red tower 30 m ahead, water on the left (north), bare ground on the right.
    tower = Box((35.0, 0.0), (10.0, 32.0), 0.0, 100.0, "red", "tower", "the tall red tower")
    lake = Landmark("the lake", "lake", "blue", (100.0, 104.0), 0.0, [], [0])
    scene = Scene(0, (-200.0, -200.0, 200.0, 200.0), [tower], [Patch("water", 0, 8, 200, 200)], [lake])
    pos, yaw = (0.0, 0.0, 10.0), 0.0
    renderer = Renderer(scene, Camera(64, 64))
    layers = renderer.render_layers(pos, yaw)
    surface, colour, depth, bearing, class_depth = patch_targets(renderer, layers, pos, yaw, patch=16)
    assert surface.shape == (16, len(SURFACES)) and colour.shape == (16, len(COLOURS))
    np.testing.assert_allclose(surface.sum(1), 1.0, atol=1e-6)
    np.testing.assert_allclose(colour.sum(1), 1.0, atol=1e-6)
    kinds, colours = _names(surface, SURFACES), _names(colour, COLOURS)
    assert kinds[0, 0] == "sky" and colours[0, 0] == "none"
    assert set(kinds[:3, 1:3].ravel()) == {"tower"} and set(colours[:3, 1:3].ravel()) == {"red"}
    assert kinds[3, 0] == "water" and kinds[3, 3] == "ground"
    # The tower's face is 30 m ahead: 30-37 m along the rays of a patch just right of centre.
    ahead = depth.reshape(4, 4)[1, 2] * math.log1p(MAX_DEPTH)
    assert math.log1p(30.0) <= ahead <= math.log1p(37.0)
    assert depth.reshape(4, 4)[0, 0] > 0.9  # mostly sky: the depth cap
    # Each class's own depth: in the top-left patch, mostly sky, the tower's edge still reads ~30 m.
    edge = class_depth.reshape(4, 4, -1)[0, 1, SURFACES.index("tower")] * math.log1p(MAX_DEPTH)
    assert 0 < surface.reshape(4, 4, -1)[0, 1, SURFACES.index("tower")] and math.log1p(29.0) <= edge <= math.log1p(45.0)
    assert np.all(class_depth[surface == 0] == 0)
    # Bearing / 45 degrees and the share of the patch that shows a landmark: the tower (a box outside
    # every landmark counts as its own) is dead ahead, the lake's centre 46 degrees to the left.
    value, shown = bearing[:, 0].reshape(4, 4), bearing[:, 1].reshape(4, 4)
    assert shown[1, 1] == 1.0 and value[1, 1] == pytest.approx(0.0, abs=1e-6)
    assert shown[3, 0] > 0.5 and value[3, 0] == pytest.approx(math.degrees(math.atan2(104, 100)) / 45, abs=1e-3)
    # Every pixel but sky and bare ground belongs to a landmark here.
    np.testing.assert_allclose(bearing[:, 1], 1 - surface[:, SURFACES.index("sky")] - surface[:, SURFACES.index("ground")],
                               atol=1e-6)


@pytest.fixture(scope="module")
def episodes(tmp_path_factory):
    from sim_bridge.export import export

    out = tmp_path_factory.mktemp("export")
    export("train", 2, out, seed=3, workers=1, image_size=32)
    return json.loads((out / "train.json").read_text())["episodes"]


def test_dense_set_is_deterministic_and_skips_views_inside_buildings(episodes):
    cfg = VisionConfig(frames=40, workers=1, seed=5)
    a, b = render_dense_set(episodes, cfg, 32, 16), render_dense_set(episodes, cfg, 32, 16)
    assert 0 < len(a.frames) <= 40 and a.frames.shape[1:] == (32, 32, 3) and a.surface.shape[1] == 4
    np.testing.assert_array_equal(a.frames, b.frames)
    with pytest.raises(VisionPretrainError):
        render_dense_set([], cfg, 32, 16)


def test_tower_learns_the_patch_labels(episodes):
    from transformers import SiglipVisionConfig, SiglipVisionModel

    torch.manual_seed(0)
    tower = SiglipVisionModel(SiglipVisionConfig(hidden_size=32, num_hidden_layers=1, num_attention_heads=2,
                                                 intermediate_size=64, image_size=32, patch_size=16))
    cfg = VisionConfig(frames=400, steps=120, batch_size=32, learning_rate=3e-3, workers=1, bearing_weight=1.0)
    data = render_dense_set(episodes, cfg, 32, 16)
    summary = pretrain_tower(tower, data, cfg, 32)
    before, after = summary["before"], summary["after"]
    assert summary["final_loss"] < 0.6 * summary["first_loss"]
    assert after["surface_acc"] > before["surface_acc"] + 0.3
    assert after["colour_acc"] > before["colour_acc"] + 0.1
    assert after["log_depth_mae"] < 0.5 * before["log_depth_mae"]
    assert after["bearing_mae_deg"] < 0.7 * before["bearing_mae_deg"]
    assert "sliver_log_depth_mae" not in after
    # Each class's own depth, where it is a sliver of its patch, is learnt when asked for.
    slivers = pretrain_tower(tower, data, replace(cfg, bearing_weight=0.0, class_depth_weight=10.0), 32)
    assert slivers["after"]["sliver_log_depth_mae"] < 0.5 * slivers["before"]["sliver_log_depth_mae"]
    with pytest.raises(VisionPretrainError, match="too few"):
        pretrain_tower(tower, render_dense_set(episodes, VisionConfig(frames=8, workers=1), 32, 16), cfg, 32)


def test_probe_trains_only_the_head(episodes, tmp_path):
    from aeroact_ros.policy.configuration import make_config
    from aeroact_ros.policy.modeling import AeroActForCausalLM
    from aeroact_ros.training.vision_pretrain import main

    torch.manual_seed(0)
    config = make_config("tiny", vocab_size=64)
    model = AeroActForCausalLM(config)
    model.save_pretrained(tmp_path / "ckpt")
    data = tmp_path / "data"
    data.mkdir()
    (data / "train.json").write_text(json.dumps({"episodes": episodes}))
    before = {k: v.clone() for k, v in model.vision_tower.state_dict().items()}
    cfg = VisionConfig(frames=200, steps=40, batch_size=16, learning_rate=3e-3, workers=1)
    summary = pretrain_tower(model.vision_tower, render_dense_set(episodes, cfg, config.vision_config.image_size,
                                                                  config.vision_config.patch_size),
                             cfg, config.vision_config.image_size, probe=True)
    assert summary["probe"] and summary["after"]["surface_acc"] > summary["before"]["surface_acc"]
    assert "bearing_mae_deg" not in summary["after"]  # untrained bearing and class-depth outputs say nothing
    assert "sliver_log_depth_mae" not in summary["after"]
    for k, v in model.vision_tower.state_dict().items():
        assert torch.equal(v, before[k]), k
    for extra in (["--save-head", str(tmp_path / "head.pt")], ["--random-init"]):
        assert main(["--policy", str(tmp_path / "ckpt"), "--data", str(data), "--frames", "120", "--steps", "2",
                     "--threads", "1", *extra]) == 0
    _flies_with_the_saved_head(tmp_path / "head.pt", episodes)
    with pytest.raises(SystemExit, match="not an AeroAct checkpoint"):
        main(["--policy", str(data), "--data", str(data)])


def _flies_with_the_saved_head(head, episodes):
    """The oracle reading a (barely trained) tower's tokens flies a whole episode through the shared loop."""
    from aeroact_ros.training.evaluate import EvalConfig, policy_factory, run_episode
    from sim_bridge.env import NavEnv
    from sim_bridge.episodes import generate_episodes

    cfg = EvalConfig(split="val_unseen", max_steps=30, oracle_tower=str(head))
    episode = generate_episodes("val_unseen", 1, 5)[0]
    env = NavEnv(split="val_unseen", image_size=64)
    result = run_episode(episode, policy_factory("perception-oracle", cfg)(env, 0), env, cfg)
    assert result["actions"] and result["steps"] >= 1


def test_cell_rays_point_through_the_patch_centres():
    from sim_bridge.oracle import cell_rays

    rays = cell_rays(2)  # row-major: top-left, top-right, bottom-left, bottom-right
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0)
    np.testing.assert_allclose(np.sign(rays[:, 1:]), [[1, 1], [-1, 1], [1, -1], [-1, -1]])  # (left, up)
    # 90 degrees over 2 cells: each centre is atan(0.5) off the axis in both directions.
    assert math.degrees(math.atan2(rays[0, 1], rays[0, 0])) == pytest.approx(math.degrees(math.atan(0.5)))


def test_a_tower_sight_shows_a_landmark_from_its_share_of_a_patch_at_its_own_depth(tmp_path):
    from aeroact_ros.policy.configuration import make_config
    from aeroact_ros.policy.modeling import AeroActForCausalLM
    from aeroact_ros.training.tower_sight import TowerSight
    from aeroact_ros.training.vision_pretrain import DenseHead
    from sim_bridge.world import Box, Landmark, Scene

    config = make_config("tiny", vocab_size=64)
    AeroActForCausalLM(config).save_pretrained(tmp_path / "ckpt")
    # A head that ignores the tokens: every patch is 30 % red tower at 50 m, the rest ground at 300 m.
    head = DenseHead(config.vision_config.hidden_size)
    ns, nc = len(SURFACES), len(COLOURS)
    bias = torch.full((2 * ns + nc + 2,), -30.0)
    bias[SURFACES.index("tower")], bias[SURFACES.index("ground")] = math.log(0.3), math.log(0.7)
    bias[ns + COLOURS.index("red")], bias[ns + COLOURS.index("none")] = math.log(0.3), math.log(0.7)
    bias[ns + nc] = math.log1p(300.0) / math.log1p(MAX_DEPTH)
    bias[-ns + SURFACES.index("tower")] = math.log1p(50.0) / math.log1p(MAX_DEPTH)
    head.proj.weight.data.zero_()
    head.proj.bias.data.copy_(bias)
    torch.save({"tower": str(tmp_path / "ckpt"), "head": head.state_dict()}, tmp_path / "head.pt")
    boxes = [Box((35.0, 0.0), (10.0, 32.0), 0.0, 100.0, "red", "tower", "the tall red tower")]
    scene = Scene(0, (-200.0, -200.0, 200.0, 200.0), boxes, [],
                  [Landmark("the tall red tower", "tower", "red", (35.0, 0.0), 100.0, [0], [])])
    frame, here = np.zeros((48, 48, 3), np.uint8), np.array([0.0, 0.0, 10.0])
    patches = (config.vision_config.image_size // config.vision_config.patch_size) ** 2
    sliver = TowerSight(tmp_path / "head.pt", cover=0.2)(frame, scene, here, ["the tall red tower"], 5.0)
    tower = sliver.points["the tall red tower"]
    assert len(tower) == patches and np.linalg.norm(tower, axis=1) == pytest.approx(np.full(patches, 50.0), rel=1e-4)
    assert not sliver.blocked  # the free space ahead is each patch's own depth: 300 m
    majority = TowerSight(tmp_path / "head.pt", cover=0.5)(frame, scene, here, ["the tall red tower"], 5.0)
    assert "the tall red tower" not in majority.points
    torch.save({"tower": str(tmp_path / "ckpt"), "head": {"proj.weight": torch.zeros(3, 3)}}, tmp_path / "old.pt")
    with pytest.raises(ValueError, match="save it again"):
        TowerSight(tmp_path / "old.pt")
