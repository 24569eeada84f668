"""`check_policy`: does a policy keep the contract the harness relies on?

In the spirit of Gymnasium's `check_env`: the policy is fed real benchmark
frames of each sample type (no-, single-, multi-target), the way the harness
feeds them (resized to its declared resolution, answers mapped back), at a
second scenario resolution too, and its answers are checked: a Prediction,
`exist_prob` a probability, `class_probs` three numbers summing to 1,
polygons N x 2 finite pixel coordinates of the image it was given, ground
truth read only if declared, `reset()` between episodes, the same answers
after a reset, `predict_batch` and `submit` equal to `predict`, and the time per call.
Each problem is one plain sentence that says how to fix it.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from policies.base import GroundTruth, Observation, Policy, Prediction, Requirements
from policies.registry import make_policy
from sim_eval.eval_data import item_to_sample
from sim_eval.open_loop import EvalSample, make_observation

TYPES = ("no-target", "single-target", "multi-target")
RESOLUTIONS = ((640, 360), (960, 540))     # the first as rendered for most policies, the second another one
POLY_TOL_PX = 0.05                          # repeat / batch answers may differ by float rounding only
PROB_TOL = 1e-4


@dataclass(frozen=True)
class Problem:
    check: str
    message: str


@dataclass(frozen=True)
class CheckReport:
    policy: str
    problems: tuple[Problem, ...]
    calls: int
    ms_per_call_p50: float | None
    reads_ground_truth: bool
    requirements: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.problems

    def format(self) -> str:
        head = (f"policy {self.policy}: {'ok' if self.ok else f'{len(self.problems)} problem(s)'} "
                f"({self.calls} calls, median {self.ms_per_call_p50:.1f} ms/call"
                f"{', reads ground truth' if self.reads_ground_truth else ''})"
                if self.ms_per_call_p50 is not None else f"policy {self.policy}: {len(self.problems)} problem(s)")
        return "\n".join([head] + [f"- {p.check}: {p.message}" for p in self.problems])

    def to_json(self) -> dict:
        return {"policy": self.policy, "ok": self.ok, "calls": self.calls, "ms_per_call_p50": self.ms_per_call_p50,
                "reads_ground_truth": self.reads_ground_truth, "requirements": self.requirements,
                "problems": [{"check": p.check, "message": p.message} for p in self.problems]}


def reference_samples(seed: int = 0, resolutions=RESOLUTIONS) -> list[EvalSample]:
    """One sample of each type at each resolution (the same scenes at both)."""
    from sim_eval.dataset import InMemorySplit
    out = []
    for w, h in resolutions:
        ds = InMemorySplit("val", n=24, seed=seed, resolution=f"{w}x{h}")
        found: dict[str, EvalSample] = {}
        for i in range(len(ds)):
            s = item_to_sample(ds[i])
            found.setdefault(s.type, s)
            if len(found) == len(TYPES):
                break
        out += [found[t] for t in TYPES if t in found]
    return out


class _Checker:
    def __init__(self, policy: Policy, max_ms: float):
        self.policy, self.max_ms = policy, max_ms
        self.problems: list[Problem] = []
        self.times: list[float] = []
        self._said: set[str] = set()

    def say(self, check: str, message: str) -> None:
        if (check, message) not in self._said:      # one line per distinct problem
            self._said.add((check, message))
            self.problems.append(Problem(check, message))

    # -- static ------------------------------------------------------------------------------------
    def static(self) -> bool:
        p = self.policy
        if not isinstance(p, Policy):
            self.say("type", f"got {type(p).__name__}, not a Policy: subclass sim_eval.Policy and implement _predict")
            return False
        if not isinstance(getattr(p, "name", None), str) or not p.name:
            self.say("name", "the policy has no name: set a class attribute `name = \"my-policy\"`")
        req = getattr(p, "requirements", None)
        if not isinstance(req, Requirements):
            self.say("requirements", f"requirements is {type(req).__name__}, not Requirements: set "
                                     f"`requirements = Requirements(...)`")
            return False
        res = req.resolution
        if res is not None and not (len(tuple(res)) == 2 and all(isinstance(v, (int, np.integer)) and 16 <= v <= 8192
                                                                 for v in res)):
            self.say("requirements", f"resolution {res!r} is not (width, height) in pixels (16-8192): "
                                     f"give two integers or None")
            return False
        return True

    # -- one call ---------------------------------------------------------------------------------
    def call(self, obs: Observation, what: str) -> Prediction | None:
        t = time.perf_counter()
        try:
            pred = self.policy.predict(obs)
        except Exception as exc:  # noqa: BLE001 - a policy's fault, reported as a sentence
            hint = ""
            req = self.policy.requirements
            if obs.depth is None and not req.depth and "depth" in str(exc).lower():
                hint = " (it seems to need depth: declare Requirements(depth=True))"
            elif obs.road is None and not req.road and "road" in str(exc).lower():
                hint = " (it seems to need the road mask: declare Requirements(road=True))"
            self.say("predict", f"predict raised {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
                                f" on {what}{hint}; it must answer every frame")
            return None
        self.times.append((time.perf_counter() - t) * 1000)
        return pred

    def answer(self, pred, obs: Observation, what: str) -> bool:
        """Check one answer against the observation it was given; True if usable."""
        if not isinstance(pred, Prediction):
            self.say("return type", f"predict returned {type(pred).__name__} on {what}: return a "
                                    f"sim_eval.Prediction(exist_prob, polygons, class_probs)")
            return False
        ok = True
        ep = pred.exist_prob
        if isinstance(ep, bool) or not isinstance(ep, (int, float, np.floating, np.integer)):
            self.say("exist_prob", f"exist_prob is {type(ep).__name__} on {what}: give a float in [0, 1]")
            ok = False
        elif not np.isfinite(ep) or not 0.0 <= float(ep) <= 1.0:
            self.say("exist_prob", f"exist_prob is {float(ep)!r} on {what}: give a probability in [0, 1] "
                                   f"(apply a sigmoid to a logit)")
            ok = False
        if pred.class_probs is not None:
            cp = np.asarray(pred.class_probs, dtype=np.float64) if np.ndim(pred.class_probs) else None
            if cp is None or cp.shape != (3,):
                self.say("class_probs", f"class_probs has shape {None if cp is None else cp.shape} on {what}: give "
                                        f"3 probabilities (no-, single-, multi-target) or None")
                ok = False
            elif not np.isfinite(cp).all() or (cp < 0).any() or abs(cp.sum() - 1.0) > 1e-3:
                self.say("class_probs", f"class_probs {np.round(cp, 4).tolist()} on {what} do not sum to 1: "
                                        f"apply a softmax")
                ok = False
        if not isinstance(pred.polygons, (list, tuple)):
            self.say("polygons", f"polygons is {type(pred.polygons).__name__} on {what}: give a list of N x 2 "
                                 f"arrays (an empty list for none)")
            return False
        W, H = obs.size
        for i, poly in enumerate(pred.polygons):
            try:
                arr = np.asarray(poly, dtype=np.float64)
            except (TypeError, ValueError):
                self.say("polygons", f"polygons[{i}] on {what} is not numeric: give an N x 2 float array")
                ok = False
                continue
            if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 3:
                self.say("polygons", f"polygons[{i}] on {what} has shape {arr.shape}: give N x 2 (x, y) vertices, "
                                     f"N >= 3")
                ok = False
                continue
            if not np.isfinite(arr).all():
                self.say("polygons", f"polygons[{i}] on {what} has NaN or infinite coordinates: drop such "
                                     f"polygons or answer absent")
                ok = False
                continue
            if (W >= 64 and H >= 64 and arr.min() >= 0.0 and arr[:, 0].max() <= 1.5 and arr[:, 1].max() <= 1.5):
                self.say("coordinates", f"polygons on {what} look normalised to 0-1: answer in pixels of the "
                                        f"{W}x{H} image you were given")
                ok = False
            elif (arr[:, 0].min() < -W or arr[:, 0].max() > 2 * W or arr[:, 1].min() < -H
                  or arr[:, 1].max() > 2 * H):
                self.say("coordinates", f"polygons on {what} reach ({arr[:, 0].min():.0f}..{arr[:, 0].max():.0f}, "
                                        f"{arr[:, 1].min():.0f}..{arr[:, 1].max():.0f}), far outside the {W}x{H} "
                                        f"image: answer in pixels of the image you were given")
                ok = False
        if pred.mask is not None:
            m = np.asarray(pred.mask)
            if m.shape != (H, W):
                self.say("mask", f"mask has shape {m.shape} on {what}, the image is {H}x{W}: give an H x W bool "
                                 f"mask of the image you were given, or None")
                ok = False
        return ok


def _same(a: Prediction, b: Prediction) -> bool:
    if not (isinstance(a, Prediction) and isinstance(b, Prediction)):
        return False
    try:
        if abs(float(a.exist_prob) - float(b.exist_prob)) > PROB_TOL or len(a.polygons) != len(b.polygons):
            return False
        for p, q in zip(a.polygons, b.polygons):
            p, q = np.asarray(p, dtype=np.float64), np.asarray(q, dtype=np.float64)
            if p.shape != q.shape or not np.allclose(p, q, atol=POLY_TOL_PX, equal_nan=True):
                return False
    except (TypeError, ValueError):
        return False
    return True


def _with_gt(obs: Observation, s: EvalSample) -> Observation:
    return replace(obs, ground_truth=GroundTruth(s.gt_exists, tuple(s.gt_polygons), s.gt_mask, s.type))


def check_policy(policy: Policy | str, checkpoint: str | None = None, *, options: dict | None = None,
                 seed: int = 0, max_ms: float = 30_000.0, samples: list[EvalSample] | None = None) -> CheckReport:
    """Check `policy` (an object, or a registry name / `pkg.module:factory` built
    with `checkpoint` and `options`) on real frames; see the module docstring."""
    if isinstance(policy, str):
        policy = make_policy(policy, checkpoint=checkpoint, **(options or {}))
    c = _Checker(policy, max_ms)
    name = getattr(policy, "name", type(policy).__name__)
    if not c.static():
        return CheckReport(str(name), tuple(c.problems), 0, None, False)
    getattr(policy, "health_check", lambda: None)()
    req = policy.requirements
    samples = samples if samples is not None else reference_samples(seed)
    try:
        policy.reset()
    except Exception as exc:  # noqa: BLE001
        c.say("reset", f"reset() raised {type(exc).__name__}: {exc}; it is called before every episode and must "
                       f"not fail")

    def frames():
        for s in samples:
            obs, sx, sy = make_observation(s, policy)
            yield s, obs, sx, sy, f"a {s.type} frame at {s.gt_mask.shape[1]}x{s.gt_mask.shape[0]}"

    first: list[Prediction | None] = []
    for s, obs, sx, sy, what in frames():
        if req.ground_truth and obs.ground_truth is None:
            c.say("ground truth", "declared ground_truth=True but got none (a harness bug: please report it)")
        if not req.ground_truth and obs.ground_truth is not None:
            c.say("ground truth", "ground truth reached a policy that did not declare it (a harness bug)")
        pred = c.call(obs, what)
        first.append(pred)
        if pred is not None:
            c.answer(pred, obs, what)
    # ground truth attached against the rules: a policy that reads it anyway answers differently
    if not req.ground_truth:
        for (s, obs, sx, sy, what), pred in zip(frames(), first):
            if pred is None:
                continue
            leaked = c.call(_with_gt(obs, s), what)
            if leaked is not None and not _same(pred, leaked):
                c.say("ground truth", f"the answer on {what} changes when ground truth is attached, though "
                                      f"requirements.ground_truth is False: do not read obs.ground_truth (or "
                                      f"declare ground_truth=True, and every table will mark the policy)")
                break
    # a new episode: reset, then the same frames must give the same answers
    try:
        policy.reset()
    except Exception:  # noqa: BLE001 - said above
        pass
    for (s, obs, sx, sy, what), pred in zip(frames(), first):
        again = c.call(obs, what)
        if pred is not None and again is not None and not _same(pred, again):
            c.say("determinism", f"the same {what} gave a different answer after reset(): seed any randomness "
                                 f"from the observation (e.g. obs.sample_id) or reset it in reset()")
            break
    # predict_batch must give what predict gives
    batch_in = [obs for _, obs, *_ in frames()][:len(TYPES)]
    try:
        batch_out = policy.predict_batch(batch_in)
    except Exception as exc:  # noqa: BLE001
        c.say("predict_batch", f"predict_batch raised {type(exc).__name__}: {exc}; it must answer a list of "
                               f"observations (the base class loops over predict)")
        batch_out = None
    if batch_out is not None:
        if not isinstance(batch_out, (list, tuple)) or len(batch_out) != len(batch_in):
            c.say("predict_batch", f"predict_batch returned {type(batch_out).__name__} of length "
                                   f"{len(batch_out) if hasattr(batch_out, '__len__') else '?'} for "
                                   f"{len(batch_in)} observations: return one Prediction per observation")
        elif not all(_same(a, b) for a, b in zip(first[:len(batch_in)], batch_out) if a is not None):
            c.say("predict_batch", "predict_batch answers differ from predict on the same frames: batched and "
                                   "single calls must agree")
    # submit (the closed loop's call: answered now, or later by the function it returns) must give what predict gives
    try:
        late = [policy.submit(o)() for o in batch_in]
    except Exception as exc:  # noqa: BLE001
        c.say("submit", f"submit raised {type(exc).__name__}: {exc}; it must return a function that gives the "
                        f"call's Prediction (the base class answers at once)")
        late = None
    if late is not None and not all(isinstance(p, Prediction) and _same(a, p)
                                    for a, p in zip(first[:len(batch_in)], late) if a is not None):
        c.say("submit", "submit(obs)() answers differ from predict(obs) on the same frames: return a function "
                        "that gives this call's Prediction")
    ms = float(np.median(c.times)) if c.times else None
    if ms is not None and ms > max_ms:
        c.say("speed", f"a call takes {ms:.0f} ms (median), over the {max_ms:.0f} ms limit: the closed loop's "
                       f"--policy-timeout would fail it; make it faster or raise the timeout")
    reqd = {"rgb": req.rgb, "depth": req.depth, "road": req.road,
            "resolution": None if req.resolution is None else list(req.resolution), "ground_truth": req.ground_truth}
    return CheckReport(policy.name, tuple(c.problems), len(c.times), ms, bool(req.ground_truth), reqd)
