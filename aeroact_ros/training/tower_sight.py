"""The perception oracle reading a trained vision tower instead of the renderer's layers.

`python -m aeroact_ros.training.vision_pretrain --policy DIR --data EXPORT --save-head HEAD` fits a
linear dense head (surface, colour, depth per patch) on DIR's frozen tower; `TowerSight(HEAD)` then
turns a camera frame into the oracle's `Sight` from the tower's patch tokens alone: a patch shows a
named landmark when its predicted surface is one of the landmark's kinds (and, for boxes, its
predicted colour the landmark's colour), at the predicted depth along the patch's centre ray. With
`aeroact-eval --policy perception-oracle --oracle-tower HEAD`, the oracle's success measures what
that tower's tokens give a policy that reads them perfectly.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from aeroact_ros.training.vision_pretrain import COLOURS, MAX_DEPTH, SURFACES, DenseHead
from sim_bridge.episodes import HFOV_DEG
from sim_bridge.oracle import Sight, named_landmarks, sight_of
from sim_bridge.world import Scene


def cell_rays(grid: int, hfov_deg: float = HFOV_DEG) -> np.ndarray:
    """(grid*grid, 3) body-frame (forward, left, up) unit rays through the patch centres, row-major."""
    t = math.tan(math.radians(hfov_deg) / 2)
    c = ((np.arange(grid) + 0.5) / grid * 2 - 1) * t
    up, right = np.meshgrid(-c, c, indexing="ij")
    rays = np.stack([np.ones_like(up), -right, up], -1).reshape(-1, 3)
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


class TowerSight:
    """A saved dense head and the tower it was fitted on (`--save-head`), as an oracle `Reader`."""

    def __init__(self, head_path: str | Path) -> None:
        from aeroact_ros.policy.modeling import AeroActForCausalLM

        saved = torch.load(head_path, map_location="cpu", weights_only=True)
        model = AeroActForCausalLM.from_pretrained(saved["tower"])
        self.tower = model.vision_tower.eval()
        vision = model.config.vision_config
        self.image_size, self.grid = vision.image_size, vision.image_size // vision.patch_size
        self.head = DenseHead(vision.hidden_size)
        self.head.load_state_dict(saved["head"])
        self.rays = cell_rays(self.grid)

    @torch.no_grad()
    def __call__(self, frame: np.ndarray, scene: Scene, position: np.ndarray, names: Sequence[str],
                 reach: float) -> Sight:
        from aeroact_ros.policy.processing import preprocess_frames

        tokens = self.tower(pixel_values=preprocess_frames([frame], self.image_size)).last_hidden_state[0]
        surface, colour, depth, _ = (t.numpy() for t in self.head(tokens))
        surface, colour = surface.argmax(-1), colour.argmax(-1)
        shown = surface != SURFACES.index("sky")
        body = self.rays * np.expm1(depth.clip(0.0, 1.0) * math.log1p(MAX_DEPTH))[:, None]
        masks = {}
        for name, lm in named_landmarks(scene, position, names):
            boxes = [scene.boxes[i] for i in lm.box_ids]
            boxed = (np.isin(surface, [SURFACES.index(b.kind) for b in boxes])
                     & np.isin(colour, [COLOURS.index(b.color) for b in boxes]))
            ground = np.isin(surface, [SURFACES.index(scene.patches[i].kind) for i in lm.patch_ids])
            masks[name] = (boxed | ground)[shown]
        return sight_of(body[shown], masks, reach)
