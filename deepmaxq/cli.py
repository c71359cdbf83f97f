"""The ``deepmaxq`` command: train, eval, trace.

Bad input (a config that does not validate, a directory that is not a run, a corrupt
checkpoint) prints one line on stderr and exits with code 2, without a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys

from deepmaxq.errors import DeepMaxQError


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's own usage errors: one line, exit 2
        self.exit(2, f"deepmaxq: error: {message}\n")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="deepmaxq", description="Hierarchical multi-agent RL with the MAXQ decomposition.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    t = sub.add_parser("train", help="train the learner a config names; writes a run directory")
    t.add_argument("config", help="a YAML config (see configs/)")
    t.add_argument("overrides", nargs="*", help="key=value overrides, e.g. learner.alpha=0.5 seed=3")
    t.add_argument("--out", help="run directory (default: runs/<env>__<learner>__<mode>__seed<k>__<time>)")
    t.add_argument("--seed", type=int, help="same as seed=N")
    t.add_argument("--no-progress", action="store_true", help="no progress bar even on a terminal")
    e = sub.add_parser("eval", help="greedy evaluation of a trained run")
    e.add_argument("run_dir")
    r = sub.add_parser("trace", help="the learned hierarchical policy from a start state (the paper's Fig. 6)")
    r.add_argument("run_dir")
    r.add_argument("--seed", type=int, default=0, help="seeds the start state")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args, extra = parser.parse_known_args(argv)
    # key=value overrides may come after options (argparse stops collecting them there)
    if extra and (args.command != "train" or any("=" not in x or x.startswith("-") for x in extra)):
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    if extra:
        args.overrides = list(args.overrides) + extra
    try:
        return _run(args)
    except DeepMaxQError as e:
        print(f"deepmaxq: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("deepmaxq: interrupted", file=sys.stderr)
        return 130


def _run(args) -> int:
    from pathlib import Path

    from deepmaxq.experiments import run
    from deepmaxq.experiments.config import load_config

    if args.command == "train":
        overrides = list(args.overrides) + ([f"seed={args.seed}"] if args.seed is not None else [])
        cfg = load_config(args.config, overrides)
        summary = run.train(cfg, Path(args.out) if args.out else None, progress=False if args.no_progress else None)
        print(json.dumps(summary, indent=2))
    elif args.command == "eval":
        print(json.dumps(run.evaluate(args.run_dir), indent=2))
    elif args.command == "trace":
        print(run.trace(args.run_dir, seed=args.seed))
    return 0


if __name__ == "__main__":
    sys.exit(main())
