"""The prompt text, shared by curation, training and the closed loop."""

from __future__ import annotations

IMAGE_TOKEN = "<image>"
ACTION_PREFIX = "Action: "


def instruction(hint: str) -> str:
    """'Fly forward-right and find the target.'; with no hint: 'Fly and find the target.'"""
    return f"Fly {hint + ' ' if hint else ''}and find the target."


def task_text(hint: str, description: str) -> str:
    """The prompt's language part, without the image token and the action prefix:
    'Fly forward-right and find the target. a red car by the fountain' (the LeRobot export's task)."""
    return f"{instruction(hint)} {description.strip()}"


def build_prompt(hint: str, description: str) -> str:
    """Everything up to and including 'Action: '; the label (digits, LAND, end-of-sequence) follows."""
    return f"{IMAGE_TOKEN}\n{task_text(hint, description)}\n{ACTION_PREFIX}"

