"""Frames split over threads (envs.kernel_threads) are the one-thread frames, pixel for pixel."""
import multiprocessing as mp

import numpy as np
import pytest

from envs import kernel_threads
from envs.config import from_dict
from envs.families import get_family
from envs.raster_area import resize_area
from envs.render import Mover, Needs, Renderer
from envs.spec import CameraSpec, ScenarioSpec
from sim_eval.bench import STANDARD_CURBSIDE


@pytest.fixture
def restore_threads():
    n = kernel_threads.threads()
    yield
    kernel_threads.set_threads(n)


def _frame(n, needs=Needs()):
    kernel_threads.set_threads(n)
    scene = get_family("curbside").build_scene(from_dict(ScenarioSpec, STANDARD_CURBSIDE))
    r = Renderer(from_dict(CameraSpec, {"width": 400, "height": 226}))
    return r.render(scene, (22.0, 1.2, 0.08), [Mover(30.0, -1.75, np.pi)], needs=needs)


@pytest.mark.parametrize("needs", [Needs(), Needs(instance=False, read_rows=np.arange(226) % 5 == 0)])
def test_split_frames_equal_one_thread(restore_threads, needs):
    one = _frame(1, needs)
    for n in (2, 3):
        f = _frame(n, needs)
        read = slice(None) if needs.read_rows is None else np.asarray(needs.read_rows, bool)   # rows resolved
        assert np.array_equal(one.rgb, f.rgb)
        assert np.array_equal(one.depth[read], f.depth[read]) and np.array_equal(one.road[read], f.road[read])
        if needs.instance:
            assert np.array_equal(one.instance, f.instance)
        assert repr([v.to_dict() for v in one.landmarks]) == repr([v.to_dict() for v in f.landmarks])  # NaN-safe
        assert not needs.instance or any(v.visible_px > 0 for v in f.landmarks)   # the counts threads add up
        for ra, rb in zip(one.regions, f.regions):
            assert np.array_equal(ra.mask_visible, rb.mask_visible) and ra.present == rb.present


def test_split_resize_equals_one_thread(restore_threads):
    img = np.random.default_rng(0).integers(0, 256, (900, 1600, 3), np.uint8)
    kernel_threads.set_threads(1)
    one = resize_area(img, (640, 360))
    kernel_threads.set_threads(2)
    assert np.array_equal(resize_area(img, (640, 360)), one)


def test_set_threads_checks_its_range(restore_threads):
    for bad in (0, kernel_threads.MAX_THREADS + 1):
        with pytest.raises(ValueError, match="allowed 1-"):
            kernel_threads.set_threads(bad)


def test_every_chunk_runs_once_on_the_threads(restore_threads):
    import threading
    kernel_threads.set_threads(2)
    done, who = [], set()

    def work(c, k):
        assert k == kernel_threads.chunks() == 2 * kernel_threads.CHUNKS_PER_THREAD
        done.append(c)
        who.add(threading.get_ident())
    for _ in range(20):
        kernel_threads.split(work)
    assert sorted(done) == sorted(list(range(kernel_threads.chunks())) * 20)
    assert threading.get_ident() in who


def test_a_failure_in_a_worker_thread_reaches_the_caller(restore_threads):
    def work(c, k):
        if c == 1:
            raise RuntimeError("chunk 1 failed")
    with pytest.raises(RuntimeError, match="chunk 1 failed"):
        kernel_threads.split(work, 2)


def _child(q):
    q.put(int(_frame(2).rgb.sum()))


def test_a_forked_child_renders_with_its_own_pool(restore_threads):
    expected = int(_frame(2).rgb.sum())          # the parent's pool exists now
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_child, args=(q,))
    p.start()
    p.join(120)
    assert p.exitcode == 0 and q.get(timeout=5) == expected
