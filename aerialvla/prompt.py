"""The prompt text, shared by curation, training and the closed loop."""

from __future__ import annotations

IMAGE_TOKEN = "<image>"
ACTION_PREFIX = "Action: "


def instruction(hint: str) -> str:
    """'Fly forward-right and find the target.'; with no hint: 'Fly and find the target.'"""
    return f"Fly {hint + ' ' if hint else ''}and find the target."


def build_prompt(hint: str, description: str) -> str:
    """Everything up to and including 'Action: '; the label (digits, LAND, end-of-sequence) follows."""
    return f"{IMAGE_TOKEN}\n{instruction(hint)} {description.strip()}\n{ACTION_PREFIX}"

