"""Saving and loading the small read-outs saved beside a checkpoint (the sight and clearance heads):
their weights as safetensors, their settings as JSON."""
from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from torch import nn


def save_head(head: nn.Module, directory: str | Path, weights: str, config: str, settings: dict[str, Any]) -> None:
    """Write `head`'s weights to `directory/weights` and `settings` (what rebuilds it) to `directory/config`."""
    from safetensors.torch import save_file

    directory = Path(directory)
    save_file({k: v.contiguous() for k, v in head.state_dict().items()}, str(directory / weights))
    (directory / config).write_text(json.dumps(settings, indent=1))


Head = TypeVar("Head", bound=nn.Module)


def load_head(directory: str | Path, weights: str, config: str, build: Callable[[dict[str, Any]], Head]) -> Head | None:
    """The head saved beside a checkpoint, `build(settings)` with its weights loaded, in eval mode;
    None when it has none."""
    from safetensors.torch import load_file

    directory = Path(directory)
    if not (directory / config).is_file():
        return None
    head = build(json.loads((directory / config).read_text()))
    head.load_state_dict(load_file(str(directory / weights)))
    return head.eval()
