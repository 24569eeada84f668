"""Render one scripted scenario to a picture (`sim-eval render`)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from envs.errors import InputError
from envs.families import get_family, make_world
from envs.render import Renderer
from envs.scenario_file import load_scenario_file
from envs.spec import ScenarioSpec
from sim_eval.draw import overlay_ground_truth, save_png, side_by_side


def find_scenario(path: str, scenario_id: str | None) -> ScenarioSpec:
    sf = load_scenario_file(path)
    if not sf.scenarios:
        raise InputError(f"{path}: holds no scripted scenarios (only generate: blocks)")
    if scenario_id is None:
        if len(sf.scenarios) == 1:
            return sf.scenarios[0]
        raise InputError(f"{path}: holds {len(sf.scenarios)} scenarios; pick one with --id "
                         f"(known: {', '.join(s.id for s in sf.scenarios)})")
    for s in sf.scenarios:
        if s.id == scenario_id:
            return s
    raise InputError(f"{path}: no scenario with id {scenario_id!r}; known: {', '.join(s.id for s in sf.scenarios)}")


def render_scenario(spec: ScenarioSpec, overlay: bool = False, topdown: bool = False) -> tuple[np.ndarray, object]:
    """The scenario's first camera frame (optionally with GT overlay and top-down view)."""
    scene = get_family(spec.family).build_scene(spec)
    frame = Renderer(spec.camera, appearance=spec.appearance).render(scene, scene.ego_start)
    img = overlay_ground_truth(frame) if overlay else frame.rgb
    if topdown:
        world = make_world(spec, scene, render_mode="rgb_array")
        td = world.render()
        world.close()
        img = side_by_side(img, td)
    return img, frame


def render_to_file(path: str, scenario_id: str | None, out: str, overlay: bool, topdown: bool) -> dict:
    spec = find_scenario(path, scenario_id)
    out_path = Path(out)
    if out_path.suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise InputError(f"--out {out}: must end in .png, .jpg or .jpeg")
    if not out_path.parent.exists():
        raise InputError(f"--out {out}: directory {out_path.parent} does not exist")
    img, frame = render_scenario(spec, overlay, topdown)
    save_png(out_path, img)
    return {"out": str(out_path), "scenario": spec.id, "frame_type": frame.frame_type,
            "present_regions": [r.index for r in frame.present_regions]}
