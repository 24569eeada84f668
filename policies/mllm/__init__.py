"""MLLM baselines over an OpenAI-compatible chat-completions API (issue 9).

    from policies.mllm import MLLMPolicy
    policy = MLLMPolicy(model="qwen2-vl-7b", base_url="http://127.0.0.1:8000/v1", format="polygon")
    policy.health_check()            # one-line ValueError if unreachable / model not served

CLI: `sim-eval eval --policy mllm --policy-opt base_url=... --policy-opt model=... [--mllm-format polygon]`.
Modules: config (MLLMConfig), prompts (the paper's two prompts), client (HTTP,
retries), parse (answer -> Prediction rules), cache (response cache), policy.
Importing this package does no network or file work.
"""
from __future__ import annotations

from policies.mllm.config import MLLMConfig, config_from_options
from policies.mllm.policy import MLLMPolicy, make_mllm
from policies.mllm.prompts import BBOX_PROMPT, POLYGON_PROMPT

__all__ = ["MLLMConfig", "MLLMPolicy", "config_from_options", "make_mllm", "BBOX_PROMPT", "POLYGON_PROMPT"]
