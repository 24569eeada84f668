"""CLI commands for bringing your own model: `policies`, `check-policy` and
`serve` (`bench remote` is in sim_eval.cli.bench). Each parses its arguments
and calls a library function (policies.registry, sim_eval.policy_check,
policies.remote.server)."""
from __future__ import annotations

import json
import sys

from sim_eval.cli.common import add_policy_args, key_values, positive_int


def _options(args) -> dict:
    return key_values(args.policy_opt, "--policy-opt")


def _cmd_policies(args) -> int:
    from policies.registry import list_policies
    entries = list_policies()
    if args.json:
        print(json.dumps([{"name": e.name, "source": e.source, "reads_ground_truth": e.reads_ground_truth,
                           "help": e.help, "options": None if e.options is None else [o.describe() for o in e.options]}
                          for e in entries]))
        return 0
    print(f"{'name':20s} {'source':36s} {'reads GT':8s} description")
    for e in entries:
        gt = "?" if e.reads_ground_truth is None else ("yes" if e.reads_ground_truth else "no")
        print(f"{e.name:20s} {e.source:36s} {gt:8s} {e.help}")
        if args.verbose and e.options:
            print(f"{'':20s} options: {', '.join(o.describe() for o in e.options)}")
    return 0


def _cmd_check_policy(args) -> int:
    from sim_eval.policy_check import check_policy
    report = check_policy(args.policy, args.checkpoint, options=_options(args), seed=args.seed,
                          max_ms=args.max_ms)
    print(json.dumps(report.to_json()) if args.json else report.format())
    return 0 if report.ok else 2


def _cmd_serve(args) -> int:
    from policies.registry import make_policy
    from policies.remote.server import PolicyServer, ServerConfig
    cfg = ServerConfig(args.host, args.port, args.max_batch, args.max_wait_ms, args.max_frame_mb, threads=args.threads)
    policy = make_policy(args.policy, checkpoint=args.checkpoint, **_options(args))
    getattr(policy, "health_check", lambda: None)()
    server = PolicyServer(policy, cfg)
    import threading
    def announce():
        server._ready.wait()
        if server.port is not None:
            print(f"serving {policy.name} on ws://{cfg.host}:{server.port} (health: "
                  f"http://{cfg.host}:{server.port}/healthz; max batch {cfg.max_batch}, wait {cfg.max_wait_ms:g} ms)",
                  flush=True)
    threading.Thread(target=announce, daemon=True).start()
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    return 0


def register(sub) -> None:
    p = sub.add_parser("policies", help="list every policy: built-in, plug-in (entry point) or registered")
    p.add_argument("--json", action="store_true")
    p.add_argument("--verbose", "-v", action="store_true", help="also list each policy's declared options")
    p.set_defaults(fn=_cmd_policies)

    c = sub.add_parser("check-policy", help="check that a policy keeps the contract (exit 0 clean, 2 otherwise)")
    add_policy_args(c, positional=True)
    c.add_argument("--seed", type=int, default=0, help="which benchmark frames to feed")
    c.add_argument("--max-ms", type=float, default=30_000.0, help="slowest median call allowed (ms)")
    c.add_argument("--json", action="store_true")
    c.set_defaults(fn=_cmd_check_policy)

    s = sub.add_parser("serve", help="serve a policy over WebSocket (remote policy protocol 1)")
    add_policy_args(s)
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, default=8765, help="0: any free port (printed)")
    s.add_argument("--max-batch", type=positive_int("--max-batch"), default=8,
                   help="most calls (from several clients) answered by one predict_batch")
    s.add_argument("--max-wait-ms", type=float, default=2.0,
                   help="how long a call waits for others to batch with (only while several clients are connected)")
    s.add_argument("--max-frame-mb", type=float, default=64.0, help="largest message accepted")
    s.add_argument("--threads", type=positive_int("--threads"), default=None,
                   help="torch CPU threads of the served model (default: torch's, one per core)")
    s.set_defaults(fn=_cmd_serve)


if __name__ == "__main__":  # pragma: no cover
    sys.exit("use: sim-eval policies | check-policy | serve")
