"""``swarm train`` and ``swarm evaluate``: the learned bidders' subcommands.

``swarm train`` takes its options from ``swarm.learn.ppo.Args`` (one option per field, the
field's docstring as help). ``swarm evaluate`` is ``swarm.learn.evaluate``. Torch is imported
only when ``swarm train`` runs.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect

from ..errors import UserError
from ..executors import add_executor_options
from ..graphs import GRAPH_KINDS
from ..options import count, number, seconds


def _field_docs(cls) -> dict[str, str]:
    """The docstring under each dataclass field (CleanRL/tyro style)."""
    docs = {}
    try:
        tree = ast.parse(inspect.getsource(cls))
    except (OSError, TypeError):
        return docs
    body = tree.body[0].body
    for a, b in zip(body, body[1:]):
        if isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant):
            docs[a.target.id] = str(b.value.value).strip()
    return docs


def _bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"expected true/false, got {text!r}")


def cmd_train(args) -> int:
    from .ppo import args_from_namespace, check_args, train
    targs = args_from_namespace(args)
    try:
        check_args(targs)
    except ValueError as exc:
        raise UserError(f"train: --{str(exc).replace('_', '-')}") from None
    history = train(targs)
    last = history["eval"][-1] if history["eval"] else {}
    print(f"trained {history['args']['name']}: {history['update']} PPO updates, "
          f"{history['elapsed_s'] / 60:.1f} min in all; dev {last.get('pct', float('nan')):.2f}% optimality, "
          f"{last.get('timeouts', 0)} timeouts; best checkpoint {history['args']['runs']}/{history['args']['name']}/best.npz")
    return 0


def cmd_train_owners(args) -> int:
    from .owners import Args, check_args, summary, train
    a = Args(**{f.name: getattr(args, f.name) for f in dataclasses.fields(Args)})
    a.train_sizes, a.train_worlds, a.dev_sizes = tuple(a.train_sizes), tuple(a.train_worlds), tuple(a.dev_sizes)
    try:
        check_args(a)
        history = train(a)
    except ValueError as exc:
        raise UserError(f"train-owners: --{str(exc).replace('_', '-')}") from None
    print(summary(history))
    return 0


def add_dataclass_options(parser, cls) -> None:
    """One option per field of ``cls``, its docstring as help: counts and sizes are never
    negative, every float is finite (the command's check_args does the rest); a tuple
    field takes one or more values."""
    docs = _field_docs(cls)
    for f in dataclasses.fields(cls):
        default = f.default
        many = isinstance(default, tuple)
        kind = {bool: _bool, int: count(0), float: number(), str: str}[type(default[0] if many else default)]
        shown = " ".join(map(str, default)) if many else (f"{default:.4g}" if isinstance(default, float) else default)
        parser.add_argument(f"--{f.name.replace('_', '-')}", dest=f.name, type=kind, default=default,
                            nargs="+" if many else None, help=f"{docs.get(f.name, '')} (default {shown})")


def cmd_evaluate(args) -> int:
    from .. import limits
    from .evaluate import run_evaluation
    for n in args.sizes:
        limits.check_team(n, "mt", "--sizes")
    try:
        run_evaluation(args)
    except ValueError as exc:
        raise UserError(f"evaluate: {exc}") from None
    return 0


def register(subparsers) -> None:
    from .ppo import Args
    p = subparsers.add_parser("train", help="train a learned bidder with PPO (CTDE, eq. 5.2 reward)")
    add_dataclass_options(p, Args)
    p.set_defaults(func=cmd_train)

    from .owners import Args as OwnerArgs
    p = subparsers.add_parser("train-owners", help="train learned-owners' owner predictor on MILP optima")
    add_dataclass_options(p, OwnerArgs)
    p.set_defaults(func=cmd_train_owners)

    p = subparsers.add_parser("evaluate", help="paired evaluation of CBBA and the learned bidders")
    p.add_argument("--sizes", type=count(2), nargs="+", default=[5, 10, 15, 20], help="robot counts")
    p.add_argument("--worlds", type=count(1), nargs="+", default=[500],
                   help="validation worlds per size (one number for all sizes, or one per size)")
    p.add_argument("--workers", "-j", type=count(1), default=2, help="processes")
    add_executor_options(p)
    p.add_argument("--algorithms", nargs="+", default=None,
                   help="default: cbba, learned-nam, learned-lstm (+ st/hybrid if shipped)")
    p.add_argument("--checkpoint", action="append", default=[], metavar="ALG=PATH",
                   help="use this checkpoint for a learned algorithm")
    p.add_argument("--merge", nargs="+", default=None, metavar="DIR",
                   help="summarise and plot earlier evaluation folders together (runs nothing)")
    p.add_argument("--baselines", nargs="+", default=["cbba"],
                   help="algorithms every other one is paired against (the first: top-level keys); "
                        "with the default --algorithms they run beside them")
    p.add_argument("--cache", default=None, help="optimum cache folder (default runs/learn_cache)")
    p.add_argument("--max-iterations", type=count(1), default=100, help="auction iteration cap (timeout)")
    p.add_argument("--graph", choices=GRAPH_KINDS, default="complete",
                   help="the validation worlds' robots on this communication graph (disk: the smallest "
                        "connected range); the optima hold on every graph")
    p.add_argument("--solve-missing", action="store_true",
                   help="solve optima not in the cache (slow for 15-20 robots); else worlds without a cached optimum get no percent optimality")
    p.add_argument("--time-limit", type=seconds, default=30.0, help="MILP time limit with --solve-missing")
    p.add_argument("--out", "-o", default="runs/evaluate", help="output folder")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_evaluate)
