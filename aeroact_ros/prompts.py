"""AeroAct's three task prompts (paper, "Unified Prompting Interface") and instruction cleanup.

Every prompt holds one `IMAGE_TOKEN` per frame, in frame order; the processor replaces each with
that frame's visual tokens. With K frames the navigation and trajectory prompts show K-1 history
frames followed by the current one (AeroAct always samples the first and the current frame).
"""
from __future__ import annotations

IMAGE_TOKEN = "<image>"
MAX_INSTRUCTION_CHARS = 2000

_PREAMBLE = "Imagine you are a robot programmed for navigation tasks. You have been given "


class PromptError(ValueError):
    """An instruction, question or frame count that cannot make a prompt."""


def clean_text(text: str, what: str = "instruction", max_chars: int = MAX_INSTRUCTION_CHARS) -> str:
    """Strip, collapse whitespace and reject empty or over-long text (raises `PromptError`).

    Image tokens in user text are removed: they would misalign images and placeholders.
    """
    if not isinstance(text, str):
        raise PromptError(f"{what} must be a string, got {type(text).__name__}")
    cleaned = " ".join(text.replace(IMAGE_TOKEN, " ").split())
    if not cleaned:
        raise PromptError(f"{what} is empty")
    if len(cleaned) > max_chars:
        raise PromptError(f"{what} has {len(cleaned)} characters, more than {max_chars}")
    return cleaned


def _observations(num_frames: int) -> str:
    if isinstance(num_frames, bool) or not isinstance(num_frames, int) or num_frames < 1:
        raise PromptError(f"num_frames must be a positive int, got {num_frames!r}")
    if num_frames == 1:
        return f"a current observation {IMAGE_TOKEN}"
    history = IMAGE_TOKEN * (num_frames - 1)
    return f"a video of historical observations {history} and current observation {IMAGE_TOKEN}"


def navigation_prompt(instruction: str, num_frames: int) -> str:
    """Embodied-navigation prompt: the model answers "The next action is ..."."""
    return (
        f"{_PREAMBLE}{_observations(num_frames)}. "
        f'Your assigned task is: "{clean_text(instruction)}". '
        "Analyze this series of images to decide your next action, which could be turning left or "
        "right by a specific degree, moving forward a certain distance, ascend or descend a certain "
        "distance, or stop if the task is completed."
    )


def spatial_prompt(question: str) -> str:
    """Spatial-perception prompt: an egocentric question about the current view (one image)."""
    return f"{_PREAMBLE}{_observations(1)}. {clean_text(question, 'question')}"


def trajectory_prompt(num_frames: int, instruction: str | None = None) -> str:
    """Trajectory-reasoning prompt: name the part of the route these frames have completed.

    AeroAct's answers are sub-instructions cut verbatim from the instruction, so when the
    instruction is given the prompt quotes it and the task becomes picking the completed span.
    """
    task = "" if instruction is None else f'Your assigned task is: "{clean_text(instruction)}". '
    return (
        f"{_PREAMBLE}{_observations(num_frames)}. {task}"
        "Summarize the trajectory shown by this series of images: which sub-instruction has been "
        "completed so far?"
    )


def count_image_tokens(prompt: str) -> int:
    """How many frames a prompt expects."""
    return prompt.count(IMAGE_TOKEN)
