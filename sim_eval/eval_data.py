"""Where open-loop evaluation gets its samples: an exported dataset
directory, or a split generated in memory (no files written)."""
from __future__ import annotations

from typing import Iterator

import numpy as np

from sim_eval.eval_sample import EvalSample
from sim_eval.stress.apply import check_open_loop
from sim_eval.stress.camera import sample_jitter
from sim_eval.stress.conditions import Stress, parse_stress


def item_to_sample(item: dict) -> EvalSample:
    from sim_eval.dataset import camera_of
    return EvalSample(
        id=item["id"], type=item["type"], family=item["family"], instruction=item["instruction"],
        rgb=item["image"], depth=item.get("depth"), road=item.get("road"), gt_mask=np.asarray(item["gt_mask"], bool),
        gt_polygons=[np.asarray(p, dtype=np.float64) for p in item["polygons"]], camera=camera_of(item),
        distance_m=item.get("distance_m"))


def split_row_id(sample_id: str, seed: int) -> str:
    """The row id of a generated split's sample: unique across splits and seeds
    (a sample id names the split and index only)."""
    return f"{sample_id}@seed{int(seed)}"


class SampleStream(Iterator[EvalSample]):
    """Samples, and where they come from (`evaluate` records `source` in the run identity);
    `camera_mount`: the severity they were rendered under (each through its drawn camera), or None."""

    def __init__(self, samples, source: dict, camera_mount: int | None = None):
        self._it = iter(samples)
        self.source = source
        self.camera_mount = camera_mount

    def __next__(self) -> EvalSample:
        return next(self._it)


def eval_samples(data: str | None = None, split: str | None = None, n: int | None = None, seed: int = 0,
                 resolution: str | None = None, workers: int = 1, stress=()) -> tuple[SampleStream, int]:
    """(samples, count) from `data` (a directory) or `split`/`n`/`seed`. Under
    `stress` camera_mount:S each generated sample is rendered, GT included,
    through a camera drawn from its seed (sim_eval.stress.camera); a
    directory's fixed images are refused."""
    from sim_eval.dataset import InMemorySplit, load_dataset
    from sim_eval.runid import check_seed
    st = stress if isinstance(stress, Stress) else parse_stress(list(stress))
    check_open_loop(st, data)
    if data is not None:
        ds = load_dataset(data)
        count = len(ds) if n is None else min(n, len(ds))
        return SampleStream((item_to_sample(ds[i]) for i in range(count)), {"data": data}), count
    check_seed(seed)
    ds = InMemorySplit(split, n=n, seed=seed, resolution=resolution, workers=workers)
    ds.jitter = sample_jitter(st, ds.camera)
    return SampleStream((_with_id(item_to_sample(it), split_row_id(it["id"], seed)) for it in ds),
                        {"split": split, "n": n, "seed": seed, "resolution": resolution},
                        st.severity("camera_mount")), len(ds)


def _with_id(sample: EvalSample, rid: str) -> EvalSample:
    sample.id = rid
    return sample
