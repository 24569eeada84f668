"""Policy failures: their reason classes, how they are counted, and the
`--max-error-rate` rule (docs/runs.md).

A policy call fails when it raises (or times out, or returns something that
is not a Prediction), or when the adapter answers but marks the answer as a
failure in `Prediction.meta["policy_error"]` (the MLLM adapter does this for
transport and parse failures; the answer is then scored as the documented
no-target answer). Rows say so in `status` / `error_class`; summaries count
failures per class and the share of policy calls that failed, so a table of
scores never hides them.
"""
from __future__ import annotations

ERROR_CLASSES = ("timeout", "connection", "http_4xx", "http_5xx", "malformed", "invalid_prediction", "exception")
META_KEY = "policy_error"          # Prediction.meta key an adapter sets to one of ERROR_CLASSES
DEFAULT_MAX_ERROR_RATE = 0.5       # share of policy calls; more failed -> the CLI exits ERROR_RATE_EXIT
ERROR_RATE_EXIT = 3


class PolicyTimeout(Exception):
    """A policy call that took longer than the loop's policy_timeout_s."""


def classify_exception(exc: BaseException) -> str:
    """The reason class of an exception a policy call raised."""
    reason = getattr(exc, "reason", None)          # adapters that classify their own failures (remote)
    if isinstance(reason, str) and reason in ERROR_CLASSES:
        return reason
    if isinstance(exc, (PolicyTimeout, TimeoutError)):
        return "timeout"
    if isinstance(exc, (ConnectionError, OSError)):
        return "connection"
    if isinstance(exc, InvalidPrediction):
        return "invalid_prediction"
    return "exception"


class InvalidPrediction(TypeError):
    """A policy returned something that is not a Prediction."""


def meta_error(pred) -> str | None:
    """The failure class an adapter recorded on its answer, if any."""
    meta = getattr(pred, "meta", None) or {}
    cls = meta.get(META_KEY)
    if cls is None:
        return None
    return cls if cls in ERROR_CLASSES else "exception"


def error_summary(rows: list[dict], closed_loop: bool) -> dict:
    """Failure counts of a run's rows: policy calls, failed calls and their
    share, failures per class, simulator errors."""
    by_class: dict[str, int] = {}
    calls = failed = sim = 0
    for r in rows:
        if r.get("status") == "sim_error":
            sim += 1
        if closed_loop:
            n = r.get("policy_calls")
            calls += int(n) if isinstance(n, int) else len(r.get("frames") or [])
            classes = r.get("error_classes")
            if isinstance(classes, dict):
                for k, v in classes.items():
                    if isinstance(v, int):
                        by_class[k] = by_class.get(k, 0) + v
                        failed += v
            elif r.get("status") == "policy_error":        # rows of older versions: one failed call
                by_class[r.get("error_class") or "exception"] = by_class.get(r.get("error_class") or "exception", 0) + 1
                failed += 1
        elif r.get("status") != "sim_error":
            calls += 1
            if r.get("status") == "policy_error":
                k = r.get("error_class") or "exception"
                by_class[k] = by_class.get(k, 0) + 1
                failed += 1
    return {"policy_calls": calls, "failed_calls": failed,
            "failed_call_rate": None if calls == 0 else round(100.0 * failed / calls, 3),
            "errors_by_class": dict(sorted(by_class.items())), "sim_errors": sim}


def format_errors(summary: dict) -> str:
    """One line: how many policy calls failed, by class (always printed beside scores)."""
    e = summary.get("errors") or {}
    rate = e.get("failed_call_rate")
    classes = ", ".join(f"{k} {v}" for k, v in (e.get("errors_by_class") or {}).items()) or "none"
    return (f"errors: {e.get('failed_calls', 0)} of {e.get('policy_calls', 0)} policy calls failed"
            f" ({'-' if rate is None else f'{rate:.1f}'}%; by class: {classes}); sim errors {e.get('sim_errors', 0)}")


def failed_calls_text(summary: dict, by_class: bool = False) -> str:
    """"failed/calls" of a summary's `errors` (with "(class n, ...)" if `by_class`), for every table."""
    e = summary.get("errors") or {}
    text = f"{e.get('failed_calls', 0)}/{e.get('policy_calls', 0)}"
    by = ", ".join(f"{k} {v}" for k, v in (e.get("errors_by_class") or {}).items()) if by_class else ""
    return text + (f" ({by})" if by else "")


def error_rate_exceeded(summary: dict, max_rate: float = DEFAULT_MAX_ERROR_RATE) -> str | None:
    """A one-line message if more than `max_rate` of the policy calls failed."""
    e = summary.get("errors") or {}
    calls, failed = e.get("policy_calls") or 0, e.get("failed_calls") or 0
    if calls and failed / calls > max_rate:
        return (f"{failed} of {calls} policy calls failed ({100.0 * failed / calls:.1f}% > --max-error-rate "
                f"{max_rate:g}); the scores are not a measurement of the policy")
    return None
