"""The ``deepmaxq`` command: train, eval, trace, sweep, compare.

Bad input (a config that does not validate, a directory that is not a run, a corrupt
checkpoint) prints one line on stderr and exits with code 2, without a traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from deepmaxq.errors import DeepMaxQError


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's own usage errors: one line, exit 2
        self.exit(2, f"deepmaxq: error: {message}\n")


def _parser() -> argparse.ArgumentParser:
    from deepmaxq import __version__

    p = _Parser(prog="deepmaxq", description="Hierarchical multi-agent RL with the MAXQ decomposition.")
    p.add_argument("--version", action="version", version=f"deepmaxq {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    t = sub.add_parser("train", help="train the learner a config names; writes a run directory")
    t.add_argument("config", nargs="?", help="a YAML config (see configs/); not with --resume")
    t.add_argument("overrides", nargs="*", help="key=value overrides, e.g. learner.alpha=0.5 seed=3; ~key removes a key")
    t.add_argument("--out", help="run directory (default: runs/<env>__<learner>__<mode>__seed<k>__<time>)")
    t.add_argument("--seed", type=int, help="same as seed=N")
    t.add_argument("--no-progress", action="store_true", help="no progress bar even on a terminal")
    t.add_argument("--resume", metavar="RUN_DIR",
                   help="continue a stopped run from its newest valid checkpoint (same result as never stopped)")
    e = sub.add_parser("eval", help="greedy evaluation of a trained run")
    e.add_argument("run_dir")
    r = sub.add_parser("trace", help="the learned hierarchical policy from a start state (the paper's Fig. 6)")
    r.add_argument("run_dir")
    r.add_argument("--seed", type=int, default=0, help="seeds the start state")
    w = sub.add_parser("sweep", help="configs x override values x seeds, in parallel; one run directory each")
    w.add_argument("overrides", nargs="+", metavar="CONFIG|key=v1,v2",
                   help="YAML configs, then key=v1,v2,... overrides (every value is a point of the grid)")
    w.add_argument("--seeds", type=int, default=1, help="seeds 0..N-1 (from --seed-start) per grid point")
    w.add_argument("--seed-start", type=int, default=0, help="first seed")
    w.add_argument("--workers", type=int, default=1, help="runs at once (1: one after another in this process)")
    w.add_argument("--backend", choices=["process", "ray"], default="process")
    w.add_argument("--address", help="Ray cluster address (ray backend; default: a local Ray instance)")
    w.add_argument("--out", help="sweep directory (default: runs/sweep__<config names>)")
    w.add_argument("--no-progress", action="store_true", help="no progress bar even on a terminal")
    c = sub.add_parser("compare", help="table over seeds and learning curves of a sweep's runs")
    c.add_argument("sweep_dir")
    c.add_argument("--no-plots", action="store_true", help="only the table (compare.md, compare.csv)")
    return p


def _override(x: str) -> bool:
    """``key=value``, or ``~key`` (remove the key)."""
    return x.startswith("~") or ("=" in x and not x.startswith("-"))


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args, extra = parser.parse_known_args(argv)
    # key=value overrides may come after options (argparse stops collecting them there); a bare
    # word goes with them, so that the config parser says what an override must look like
    unknown = extra if args.command not in ("train", "sweep") else [x for x in extra if x.startswith("-") and not _override(x)]
    if unknown:
        parser.error(f"unrecognized arguments: {' '.join(unknown)}")
    if extra:
        args.overrides = list(args.overrides) + extra
    try:
        return _run(args)
    except DeepMaxQError as e:
        print(f"deepmaxq: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `deepmaxq trace RUN | head`: the reader has gone; nothing to report
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # (Python's advice for SIGPIPE)
        return 0
    except KeyboardInterrupt as e:  # Ctrl-C, or a sweep's SIGTERM (Terminated, with its signum)
        again = " (run the same command again to finish it: finished runs are skipped, unfinished ones resume)"
        signum = getattr(e, "signum", 2)
        print(f"deepmaxq: interrupted by signal {signum}" + (again if args.command == "sweep" else ""), file=sys.stderr)
        return 128 + signum


def _run(args) -> int:
    from pathlib import Path

    from deepmaxq.experiments import run
    from deepmaxq.experiments.config import load_config

    if args.command == "train":
        from deepmaxq.errors import ConfigError

        progress = False if args.no_progress else None
        try:
            if args.resume:
                if args.config or args.overrides or args.seed is not None or args.out:
                    raise ConfigError("--resume continues a run with its own config: give no CONFIG, overrides, --seed or --out")
                summary = run.resume(args.resume, progress=progress)
            else:
                if not args.config:
                    raise ConfigError("train needs a CONFIG (a YAML file, see configs/) or --resume RUN_DIR")
                if args.seed is not None and any(o.startswith("seed=") and o != f"seed={args.seed}" for o in args.overrides):
                    raise ConfigError(f"give the seed once: --seed {args.seed} and an override seed=...")
                overrides = list(args.overrides) + ([f"seed={args.seed}"] if args.seed is not None else [])
                cfg = load_config(args.config, overrides)
                summary = run.train(cfg, Path(args.out) if args.out else None, progress=progress)
        except run.Interrupted as e:
            print(f"deepmaxq: interrupted: checkpoint saved to {e.path}; continue with: "
                  f"deepmaxq train --resume {e.run_dir}", file=sys.stderr)
            return 128 + e.signum
        print(json.dumps(summary, indent=2))
    elif args.command == "eval":
        print(json.dumps(run.evaluate(args.run_dir), indent=2))
    elif args.command == "trace":
        print(run.trace(args.run_dir, seed=args.seed))
    elif args.command == "sweep":
        from deepmaxq.experiments.sweep import SweepError, sweep

        configs = [x for x in args.overrides if not _override(x)]
        grid = [x for x in args.overrides if _override(x)]
        seeds = list(range(args.seed_start, args.seed_start + args.seeds)) if args.seeds >= 1 else []
        res = sweep(configs, seeds, grid, out=args.out, workers=args.workers, backend=args.backend,
                    address=args.address, progress=False if args.no_progress else None)
        print(f"sweep {res.out}: {len(res.ran)} ran, {len(res.skipped)} skipped (finished earlier), "
              f"{len(res.failed)} failed, {res.wall_s:.1f}s")
        if res.failed:
            n = len(res.failed)
            raise SweepError(f"{n} run{'s' if n > 1 else ''} failed: {', '.join(res.failed)} (each run's error.txt holds its traceback)")
    elif args.command == "compare":
        from deepmaxq.experiments.compare import compare

        out = compare(args.sweep_dir, plots=not args.no_plots)
        print(out["text"])
        print(f"wrote {out['markdown']}, {out['csv']}" + (f" and {len(out['plots'])} plots in {out['plots'][0].parent}" if out["plots"] else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
