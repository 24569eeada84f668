"""The paper's two zero-shot MLLM prompts (appendix "Baselines"), word for word.

The LaTeX source's quotes are rendered as plain ASCII: ``...'' -> "...",
`...' -> '...', \\_ -> _, \\{ \\} -> { }. Nothing else is changed; in particular
the bbox prompt ends without a full stop, exactly as in the paper (its closing
quote comes before the period), and the polygon prompt says "a 6 points polygon
with 12 points" as the paper does.

How the instruction is added (the paper does not say; this is our rule): the
user message holds the image first, then one text part

    <prompt>\\n\\nInstruction: <instruction>

with the instruction stripped of surrounding whitespace. No system message.
"""
from __future__ import annotations

from envs.errors import InputError

BBOX_PROMPT = (
    "Given an image and a movement instruction, analyze if there is a target region for the movement. "
    "If it exists, identify the region by specifying a bounding box with two points in 2D coordinates. "
    "The top-left and bottom-right corners of the box that surrounds the target area. "
    "If there are multiple options, list them all. "
    "Return the response in the following JSON format: "
    "{\"has_target\": boolean, \"bbox\": [[[x1, y1], [x2, y2]], ... [[x1, y1], [x2, y2]]] or null}. "
    "The coordinates should be in pixels relative to the top-left corner of the image. "
    "If there is no target region, set 'bbox' to null"
)

POLYGON_PROMPT = (
    "Given an image and a movement instruction, analyze if there is a target region for the movement. "
    "If it exists, identify the region by specifying a 6 points polygon with 12 points in 2D coordinates. "
    "If there are multiple options, list them all. "
    "Return the response in the following JSON format: "
    "'{\"has_target\": boolean, \"polygon\": [[[x1, y1], [x2, y2], [x3, y3], [x4, y4], [x5, y5], [x6, y6]], ... "
    "[[x1, y1], [x2, y2], [x3, y3], [x4, y4], [x5, y5], [x6, y6]]] or null}'. "
    "The coordinates should be in pixels relative to the top-left corner of the image. "
    "If there is no target region, set 'polygon' to null."
)

PROMPTS = {"bbox": BBOX_PROMPT, "polygon": POLYGON_PROMPT}


def prompt_text(fmt: str, instruction: str) -> str:
    """The text part of the user message for `fmt` ("bbox" or "polygon")."""
    if fmt not in PROMPTS:
        raise InputError(f"unknown MLLM format {fmt!r}; allowed: bbox, polygon")
    return f"{PROMPTS[fmt]}\n\nInstruction: {str(instruction).strip()}"


def build_messages(fmt: str, instruction: str, image_data_url: str, detail: str | None = None) -> list[dict]:
    """OpenAI chat `messages`: one user message, image then text."""
    image = {"url": image_data_url}
    if detail:
        image["detail"] = detail
    return [{"role": "user", "content": [
        {"type": "image_url", "image_url": image},
        {"type": "text", "text": prompt_text(fmt, instruction)},
    ]}]
