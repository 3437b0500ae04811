"""sim_bridge.plot: figures are written, bad input is rejected, the CLI runs end to end."""
import json

import numpy as np
import pytest
from PIL import Image

from sim_bridge.plot import PlotError, frames_strip, load_trajectory, main, plot_episode
from sim_bridge.world import generate_scene


def test_plot_episode_writes_png(tmp_path):
    scene = generate_scene(1)
    ref = [(0.0, 0.0, 2.0), (0.0, 40.0, 20.0), (30.0, 60.0, 30.0)]
    exe = [(0.0, 0.0, 2.0), (3.0, 38.0, 18.0), (25.0, 55.0, 29.0)]
    out = plot_episode(scene, ref, exe, ref[-1], 20.0, tmp_path / "a" / "ep.png", "fly north")
    img = np.asarray(Image.open(out))
    assert img.shape[0] > 300 and img.shape[1] > 600
    assert img[..., :3].std() > 20  # not blank
    assert plot_episode(scene, ref, None, ref[-1], 20.0, tmp_path / "b.png").exists()
    with pytest.raises(PlotError):
        plot_episode(scene, [], exe, ref[-1], 20.0, tmp_path / "c.png")


def test_frames_strip(tmp_path):
    frames = [np.full((32, 32, 3), v, np.uint8) for v in (0, 128, 255)]
    out = frames_strip(frames, ["a", "b", "c"], tmp_path / "s.png", cols=2)
    assert Image.open(out).size[0] > 100
    with pytest.raises(PlotError):
        frames_strip(frames, ["a"], tmp_path / "t.png")


def test_load_trajectory(tmp_path):
    p = tmp_path / "t.json"
    p.write_text(json.dumps({"path": [[0, 0, 1], [1, 2, 3]]}))
    assert load_trajectory(p) == [(0, 0, 1), (1, 2, 3)]
    p.write_text(json.dumps([[0, 0, 1]]))
    assert load_trajectory(p) == [(0, 0, 1)]
    p.write_text(json.dumps({"other": 1}))
    with pytest.raises(PlotError):
        load_trajectory(p)
    with pytest.raises(PlotError):
        load_trajectory(tmp_path / "missing.json")


def test_cli(tmp_path, capsys):
    from sim_bridge.episodes import generate_episode

    ep = generate_episode("val_unseen", 0, 0)
    traj = tmp_path / "traj.json"
    traj.write_text(json.dumps({"path": ep.reference_path[::2]}))
    rc = main(["--split", "val_unseen", "--seed", "0", "--episode-index", "0", "--out", str(tmp_path / "m.png"),
               "--trajectory", str(traj), "--frames-out", str(tmp_path / "f.png"), "--frames", "4",
               "--map-out", str(tmp_path / "city.png")])
    assert rc == 0
    for name in ("m.png", "f.png", "city.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    assert main(["--split", "nope", "--out", str(tmp_path / "x.png")]) == 2
    assert "unknown split" in capsys.readouterr().err
