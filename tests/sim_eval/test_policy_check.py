"""check_policy passes every built-in policy and names each broken contract."""
from __future__ import annotations

import time

import numpy as np
import pytest

from policies.base import Policy, Prediction, Requirements
from policies.registry import make_policy
from policies.remote.server import PolicyServer, ServerConfig
from sim_eval.cli import main
from sim_eval.policy_check import check_policy, reference_samples
from tests.policies.fake_openai import FakeOpenAI, reply


@pytest.fixture(scope="module")
def samples():
    return reference_samples()


TRI = np.array([[100.0, 200.0], [200.0, 200.0], [150.0, 300.0]])


class Good(Policy):
    name = "good"

    def _predict(self, obs):
        return Prediction(0.9, [TRI.copy()], np.array([0.1, 0.8, 0.1]))


def broken(**attrs):
    return type("Broken", (Good,), attrs)()


BROKEN = {
    "return type": broken(_predict=lambda self, obs: {"exist_prob": 1.0}),
    "predict": broken(_predict=lambda self, obs: 1 / 0),
    "exist_prob": broken(_predict=lambda self, obs: Prediction(1.5, [TRI])),
    "class_probs": broken(_predict=lambda self, obs: Prediction(0.9, [TRI], np.array([0.5, 0.5, 0.5]))),
    "polygons": broken(_predict=lambda self, obs: Prediction(0.9, [np.array([[1.0, np.nan], [2, 2], [3, 1]])])),
    "coordinates": broken(_predict=lambda self, obs: Prediction(0.9, [TRI / 1000.0])),
    "mask": broken(_predict=lambda self, obs: Prediction(0.9, [TRI], mask=np.zeros((10, 10), bool))),
    "ground truth": broken(predict=lambda self, obs: Prediction(1.0 if obs.ground_truth is not None else 0.0, [])),
    "reset": broken(reset=lambda self: 1 / 0),
    "determinism": broken(_predict=lambda self, obs: Prediction(float(np.random.default_rng().random()), [])),
    "predict_batch": broken(predict_batch=lambda self, batch: []),
    "submit": broken(submit=lambda self, obs: lambda: Prediction(0.1, [])),
    "speed": broken(_predict=lambda self, obs: (time.sleep(0.03), Prediction(0.9, [TRI]))[1]),
    "requirements": broken(requirements=Requirements(resolution=(0, 0))),
    "name": broken(name=""),
    "type": object(),
}


@pytest.mark.parametrize("check", sorted(BROKEN))
def test_each_broken_contract_is_named(samples, check):
    report = check_policy(BROKEN[check], samples=samples, max_ms=20.0)
    assert not report.ok
    assert check in {p.check for p in report.problems}, report.format()
    assert all(len(p.message.splitlines()) == 1 for p in report.problems)


def test_a_good_policy_is_clean(samples):
    report = check_policy(Good(), samples=samples, max_ms=20.0)
    assert report.ok, report.format()
    assert report.calls >= 12 and report.ms_per_call_p50 is not None


@pytest.mark.parametrize("name", ["oracle", "noisy-oracle", "no-target", "lane-ahead", "random", "gt-existence+lane", "gennav",
                                  "gennav-paper", "my-policy"])
def test_every_builtin_and_the_example_plugin_pass(samples, name):
    report = check_policy(make_policy(name), samples=samples)
    assert report.ok, report.format()


def test_mllm_and_remote_pass(samples, tmp_path):
    with FakeOpenAI(default=reply('{"has_target": true, "bbox": [100, 120, 300, 200]}')) as srv:
        p = make_policy("mllm", base_url=srv.base_url, model="fake", cache_dir="none", retries=0)
        report = check_policy(p, samples=samples)
    assert report.ok, report.format()
    with PolicyServer(make_policy("random", seed=2), ServerConfig(port=0)) as srv:
        report = check_policy(make_policy("remote", url=srv.url), samples=samples)
    assert report.ok, report.format()


def test_cli_exit_codes(capsys):
    assert main(["check-policy", "lane-ahead"]) == 0
    assert "policy lane-ahead: ok" in capsys.readouterr().out
    assert main(["check-policy", "tests.sim_eval.test_policy_check:Good"]) == 0
    assert main(["check-policy", "lane-ahead", "--policy-opt", "ahead_m=500"]) == 2
    assert "allowed: ahead_m (float 4.0..200.0)" in capsys.readouterr().err
