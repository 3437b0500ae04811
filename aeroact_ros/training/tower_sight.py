"""The perception oracle reading a trained vision tower instead of the renderer's layers.

`python -m aeroact_ros.training.vision_pretrain --policy DIR --data EXPORT --save-head HEAD` fits a
linear dense head (surface and colour fractions, depth, each surface class's depth per patch) on
DIR's frozen tower; `TowerSight(HEAD)` then turns a camera frame into the oracle's `Sight` from the
tower's patch tokens alone: a patch shows a named landmark when the predicted share of one of its
kinds (and, for boxes, of its colour) reaches `cover`, at that kind's predicted depth along the
patch's centre ray. With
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
from sim_bridge.oracle import Sight, cell_rays, named_landmarks, sight_of
from sim_bridge.world import PATCH_KINDS, Scene


class TowerSight:
    """A saved dense head and the tower it was fitted on (`--save-head`), as an oracle `Reader`.

    A patch shows a named landmark when the head gives the landmark's surface kind (and, for a box,
    its colour) at least `cover` of the patch, at that kind's own predicted depth."""

    def __init__(self, head_path: str | Path, cover: float = 0.5) -> None:
        from aeroact_ros.policy.modeling import AeroActForCausalLM

        if not 0.0 < cover <= 1.0:
            raise ValueError(f"a tower's patch shows a landmark covering a share in (0, 1] of it, got {cover}")
        saved = torch.load(head_path, map_location="cpu", weights_only=True)
        model = AeroActForCausalLM.from_pretrained(saved["tower"])
        self.tower = model.vision_tower.eval()
        vision = model.config.vision_config
        self.image_size, self.grid = vision.image_size, vision.image_size // vision.patch_size
        self.head = DenseHead(vision.hidden_size)
        try:
            self.head.load_state_dict(saved["head"])
        except RuntimeError as exc:
            raise ValueError(f"{head_path} is a dense head of an older layout: save it again with "
                             "`python -m aeroact_ros.training.vision_pretrain --save-head`") from exc
        self.rays, self.cover = cell_rays(self.grid), cover

    @torch.no_grad()
    def __call__(self, frame: np.ndarray, scene: Scene, position: np.ndarray, names: Sequence[str],
                 reach: float) -> Sight:
        from aeroact_ros.policy.processing import preprocess_frames

        tokens = self.tower(pixel_values=preprocess_frames([frame], self.image_size)).last_hidden_state[0]
        s_logits, c_logits, depth, _, class_depth = self.head(tokens)
        surface, colour = s_logits.softmax(-1).numpy(), c_logits.softmax(-1).numpy()
        metres = np.expm1(torch.cat([depth[:, None], class_depth], 1).clamp(0.0, 1.0).numpy() * math.log1p(MAX_DEPTH))
        shown = surface.argmax(-1) != SURFACES.index("sky")  # free space: each patch's mean depth
        landmarks = {}
        for name, lm in named_landmarks(scene, position, names):
            kinds = [SURFACES.index(scene.boxes[i].kind) for i in lm.box_ids]
            kinds += [SURFACES.index(scene.patches[i].kind) for i in lm.patch_ids]
            colours = [COLOURS.index(scene.boxes[i].color) for i in lm.box_ids]
            points = []
            for kind in sorted(set(kinds)):
                hit = surface[:, kind] >= self.cover
                if SURFACES[kind] not in PATCH_KINDS:  # a box kind: its colour too
                    hit &= colour[:, colours].max(-1) >= self.cover
                points.append(self.rays[hit] * metres[hit, 1 + kind, None])
            landmarks[name] = np.concatenate(points)
        return sight_of(self.rays[shown] * metres[shown, :1], landmarks, reach)
