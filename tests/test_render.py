"""sim_bridge.render: projection conventions, occlusion, determinism and the top-down map."""
import math

import numpy as np
import pytest

from sim_bridge.render import Camera, Renderer, RenderError, map_transform, render_topdown
from sim_bridge.world import PALETTE, Box, Scene, generate_scene


def _scene(*boxes: Box) -> Scene:
    return Scene(0, (-100.0, -100.0, 100.0, 100.0), list(boxes), [], [])


def _box(x: float, y: float, color: str, size: float = 6.0, z0: float = 0.0, z1: float = 20.0) -> Box:
    return Box((x, y), (size, size), z0, z1, color, "building", color)


CAM = Camera(64, 64)
CENTER = (32, 32)


def test_box_ahead_is_in_the_centre_with_its_colour():
    layers = Renderer(_scene(_box(30, 0, "red")), CAM).render_layers((0, 0, 10), 0.0)
    assert layers.rgb.shape == (64, 64, 3) and layers.rgb.dtype == np.uint8
    assert layers.box_index[CENTER] == 0
    r, g, b = layers.rgb[CENTER].astype(int)
    assert r > 2 * g and r > 2 * b  # red, shaded and fogged
    assert layers.depth[CENTER] == pytest.approx(27.0, abs=0.05)  # the -x face at x = 27


def test_box_behind_is_not_drawn():
    layers = Renderer(_scene(_box(30, 0, "red")), CAM).render_layers((0, 0, 10), math.pi)
    assert not (layers.box_index >= 0).any()


@pytest.mark.parametrize("order", [0, 1])
def test_nearer_box_occludes_farther(order):
    near, far = _box(20, 0, "blue"), _box(50, 0, "red", size=20, z1=40)
    boxes = [near, far] if order == 0 else [far, near]
    layers = Renderer(_scene(*boxes), CAM).render_layers((0, 0, 10), 0.0)
    assert layers.box_index[CENTER] == boxes.index(near)
    assert (layers.box_index == boxes.index(far)).any()  # the far box shows around the near one


def test_yaw_convention_east_zero_ccw_positive():
    r = Renderer(_scene(_box(0, 30, "green")), CAM)
    assert r.render_layers((0, 0, 10), math.pi / 2).box_index[CENTER] == 0  # north = yaw +90 deg
    cols = np.nonzero(r.render_layers((0, 0, 10), math.radians(60)).box_index == 0)[1]
    assert cols.size and cols.mean() < 32  # facing north-east, north is on the left
    cols = np.nonzero(r.render_layers((0, 0, 10), math.radians(120)).box_index == 0)[1]
    assert cols.size and cols.mean() > 32


def test_pitch_positive_looks_down_and_ground_is_textured():
    r = Renderer(_scene(), CAM)
    level, down = r.render_layers((0, 0, 30), 0.0), r.render_layers((0, 0, 30), 0.0, pitch=0.5)
    assert (down.box_index == -1).mean() > (level.box_index == -1).mean() > 0.4
    assert (level.box_index[:20] == -2).all()  # sky on top


def test_sky_gradient_and_fog():
    rgb = Renderer(_scene(), CAM).render((0, 0, 30), 0.0)
    assert rgb[0, 32, 2] > rgb[0, 32, 0] and rgb[0, 32].sum() < rgb[31, 32].sum()  # bluer, darker zenith
    far = Renderer(_scene(_box(90, 0, "red", size=4)), CAM).render((0, 0, 10), 0.0)
    near = Renderer(_scene(_box(15, 0, "red", size=4)), CAM).render((0, 0, 10), 0.0)
    def redness(p):
        return int(p[0]) - int(p[2])
    assert redness(near[CENTER]) > redness(far[CENTER]) > 0


def _ray_cast_reference(scene: Scene, r: Renderer, pos, yaw) -> np.ndarray:
    """Nearest box per pixel by brute-force slab tests."""
    rays = r._pitch_rays(0.0)
    d = np.stack([math.cos(yaw) * rays.fwd - math.sin(yaw) * rays.left,
                  math.sin(yaw) * rays.fwd + math.cos(yaw) * rays.left, rays.up], 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (scene.box_lo[None] - pos) / d[:, None]
        t1 = (scene.box_hi[None] - pos) / d[:, None]
    tn = np.nanmax(np.minimum(t0, t1), axis=2)
    tf = np.nanmin(np.maximum(t0, t1), axis=2)
    hit = (tn <= tf) & (tf > 0)
    tn = np.where(hit, tn, np.inf)
    best = np.argmin(tn, axis=1)
    return np.where(np.isfinite(tn.min(axis=1)), best, -9).reshape(r.camera.height, r.camera.width)


@pytest.mark.parametrize("seed", [0, 1000])
def test_painter_order_matches_ray_casting(seed):
    scene = generate_scene(seed)
    r = Renderer(scene, Camera(96, 96))
    rng = np.random.default_rng(seed)
    for _ in range(6):
        pos = np.array([*rng.uniform(-180, 180, 2), rng.uniform(3, 90)])
        if scene.collides(pos, 1.0):
            continue
        yaw = float(rng.uniform(-math.pi, math.pi))
        got = r.render_layers(pos, yaw).box_index
        ref = _ray_cast_reference(scene, r, pos, yaw)
        boxes = ref >= 0
        if not boxes.any():
            continue
        wrong = boxes & (got != ref)
        # fillConvexPoly covers pixels up to half a pixel outside a face, so edges may differ; a
        # mismatch away from any edge of the box that was drawn there is an ordering error.
        pad = np.pad(ref, 1, constant_values=-9)
        near_edge = np.stack([pad[i:i + 96, j:j + 96] for i in range(3) for j in range(3)]) == got[None]
        assert (wrong & ~near_edge.any(0)).sum() / boxes.sum() < 0.015
        assert wrong.sum() / boxes.sum() < 0.1


def test_deterministic_and_configurable():
    scene = generate_scene(2)
    pose = ((-50.0, -60.0, 35.0), 0.8)
    a = Renderer(scene).render(*pose)
    assert a.shape == (224, 224, 3)
    assert np.array_equal(a, Renderer(scene).render(*pose))
    assert Renderer(scene, Camera(160, 120, 70.0)).render(*pose).shape == (120, 160, 3)


def test_bad_input_raises():
    r = Renderer(_scene(), CAM)
    with pytest.raises(RenderError):
        r.render((0, 0), 0.0)
    with pytest.raises(RenderError):
        r.render((0, 0, float("nan")), 0.0)
    with pytest.raises(RenderError):
        r.render((0, 0, 10), 0.0, pitch=2.0)
    with pytest.raises(RenderError):
        Camera(0, 10)


def test_topdown_map():
    scene = generate_scene(4)
    img = render_topdown(scene, 400, labels=False)
    assert img.shape == (400, 400, 3)
    tf = map_transform(scene, 400)
    b = max(scene.boxes, key=lambda b: b.size[0] * b.size[1])
    c, r = tf.world_to_px(*b.center)
    pix = img[int(r), int(c)].astype(float)
    expected = np.array(PALETTE[b.color], float)
    assert np.abs(pix / max(pix.max(), 1) - expected / max(expected.max(), 1)).max() < 0.2  # same hue
    water = next(p for p in scene.patches if p.kind == "water")
    c, r = tf.world_to_px(water.xmin + 3, water.center[1])
    assert img[int(r), int(c), 2] > img[int(r), int(c), 0]
    assert not np.array_equal(render_topdown(scene, 400), img)  # labels drawn


def test_ground_under_a_downward_camera_is_the_patch_below():
    from sim_bridge.world import Patch
    scene = Scene(0, (-100.0, -100.0, 100.0, 100.0), [], [Patch("water", 20, -10, 60, 10), Patch("grass", -60, -10, -20, 10)], [])
    r = Renderer(scene, CAM)
    water, grass = r.render((40, 0, 30), 0.0, pitch=math.radians(85)), r.render((-40, 0, 30), 0.0, pitch=math.radians(85))
    assert water[CENTER][2] > water[CENTER][0] + 40  # blue
    assert grass[CENTER][1] > grass[CENTER][0] + 20 and grass[CENTER][1] > grass[CENTER][2]  # green
    # looking east from above the water's west edge: water ahead-below, pavement behind
    edge = r.render_layers((15, 0, 20), 0.0, pitch=math.radians(45))
    assert edge.box_index[CENTER] == -1 and edge.rgb[CENTER][2] > edge.rgb[CENTER][0] + 30


def test_ray_directions_with_depth_give_the_hit_point():
    r = Renderer(_scene(_box(30, 0, "red")), CAM)
    pos = np.array([0.0, 0.0, 10.0])
    layers = r.render_layers(pos, 0.0)
    dirs = r.ray_directions(0.0)
    assert dirs.shape == (64 * 64, 3)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0, atol=1e-5)
    centre = CENTER[0] * 64 + CENTER[1]
    hit = pos + layers.depth.ravel()[centre] * dirs[centre]
    assert hit[0] == pytest.approx(27.0, abs=0.05)  # the box's -x face
    # Facing north (yaw 90 deg), a ray to the right of centre points east.
    right = r.ray_directions(math.pi / 2)[CENTER[0] * 64 + 60]
    assert right[0] > 0.5 and right[1] > 0
