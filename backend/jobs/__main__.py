"""Command line of the job queue: `python -m backend.jobs {submit,status,cancel,list,log,kinds,worker} ...`.

See the package docstring of `backend.jobs` for every command and option.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from backend.errors import RepSAMError

__all__ = ["main"]


def _fmt_time(t: float | None) -> str:
    return "-" if t is None else time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(t))


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m backend.jobs", description="RepSAM Studio job queue.")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--workspace", default="sessions", help="workspace root (default: sessions)")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("submit", parents=[common], help="validate and queue a job; prints its id")
    p.add_argument("kind", help="job kind (see `kinds`)")
    p.add_argument("--config", default="{}", help="the kind's config as a JSON object (default: {})")
    p.add_argument("--priority", type=int, default=0, help="higher runs first (default: 0)")
    p.add_argument("--resources", default=None, help='JSON, e.g. \'{"num_gpus": 1}\' (Ray executor)')
    p.add_argument("--max-attempts", type=int, default=3, help="runs allowed when workers die (default: 3)")

    p = sub.add_parser("status", parents=[common], help="show one job")
    p.add_argument("id", type=int)
    p.add_argument("--json", action="store_true", help="print the JobStatus as JSON")

    p = sub.add_parser("cancel", parents=[common], help="cancel a job")
    p.add_argument("id", type=int)

    p = sub.add_parser("list", parents=[common], help="list jobs, newest first")
    p.add_argument("--state", action="append", default=None, help="only this state (repeatable)")
    p.add_argument("--limit", type=int, default=50)
    p.add_argument("--json", action="store_true", help="print a JSON list of JobStatus")

    p = sub.add_parser("log", parents=[common], help="print the tail of a job's log")
    p.add_argument("id", type=int)
    p.add_argument("--lines", type=int, default=200)

    sub.add_parser("kinds", help="list the registered job kinds")
    sub.add_parser("worker", add_help=False, help="run a worker (same options as python -m backend.jobs.worker)")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns the exit code (2 on a user error, with the reason on stderr)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["worker"]:
        from backend.jobs.worker import main as worker_main

        return worker_main(argv[1:])
    args = _parser().parse_args(argv)
    try:
        return _run(args)
    except RepSAMError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    from backend.errors import ConfigError
    from backend.jobs.client import JobQueue
    from backend.jobs.kinds import get_kind, kind_names

    if args.command == "kinds":
        for name in kind_names():
            kind = get_kind(name)
            print(f"{name:12s} {'resumable ' if kind.resumable else ''}{kind.description}")
        return 0
    with JobQueue(args.workspace) as queue:
        if args.command == "submit":
            try:
                config = json.loads(args.config)
                resources = json.loads(args.resources) if args.resources else None
            except json.JSONDecodeError as exc:
                raise ConfigError(f"--config/--resources must be JSON ({exc}); e.g. --config '{{\"seconds\": 2}}'")
            print(queue.submit(args.kind, config, priority=args.priority, resources=resources,
                               max_attempts=args.max_attempts))
        elif args.command == "status":
            status = queue.status(args.id)
            if args.json:
                print(status.to_json())
            else:
                print(f"job {status.id} ({status.kind}): {status.state.value}, {status.progress:.0%}"
                      f"{'' if status.step is None else f' step {status.step}'} - {status.message}")
                print(f"  attempts {status.attempts}/{status.max_attempts}, worker {status.worker or '-'}, "
                      f"created {_fmt_time(status.created)}, started {_fmt_time(status.started)}, "
                      f"finished {_fmt_time(status.finished)}")
                if status.result is not None:
                    print(f"  result {json.dumps(status.result)}")
                if status.error:
                    print(f"  error {status.error}")
                for path in status.artifacts:
                    print(f"  artifact {path}")
        elif args.command == "cancel":
            status = queue.cancel(args.id)
            print(f"job {status.id}: {status.state.value}"
                  f"{' (cancel requested)' if status.cancel_requested and not status.done else ''}")
        elif args.command == "list":
            listed = queue.list(states=args.state, limit=args.limit)
            if args.json:
                print(json.dumps([s.to_dict() for s in listed]))
            else:
                print(f"{'id':>6}  {'kind':12s} {'state':10s} {'progress':>8}  {'attempts':>8}  created")
                for s in listed:
                    print(f"{s.id:>6}  {s.kind:12s} {s.state.value:10s} {s.progress:>8.0%}  "
                          f"{s.attempts:>8}  {_fmt_time(s.created)}")
        elif args.command == "log":
            print("\n".join(queue.log_tail(args.id, lines=args.lines)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
