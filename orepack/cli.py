"""The ``orepack`` command (contract in docs/architecture.md: scripts and checks call it).

Each verb parses its options here and calls one library function; bad input (an
:class:`~orepack.errors.OrepackError`) prints one line naming what is wrong and exits with 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence

from .errors import OrepackError

__all__ = ["main", "build_parser"]


def _cmd_lab(a: argparse.Namespace) -> int:
    from app.main import run_lab

    return run_lab(
        host=a.host,
        port=a.port,
        viser_port=a.viser_port,
        data_dir=a.data_dir,
        token=a.token,
        no_token=a.no_token,
        allowed_hosts=a.allowed_host,
    )


def _cmd_evaluate(a: argparse.Namespace) -> int:
    from .evaluate import evaluate, format_report

    kw = dict(
        policy=a.policy,
        library=a.library,
        instance=a.instance,
        bin=a.bin,
        mode=a.mode,
        episodes=a.episodes,
        seed=a.seed,
        notice=lambda m: print(m, file=sys.stderr),
        search=a.search,
    )
    if a.ray is not None:  # the same episodes, split over Ray tasks (docs/scaling.md)
        from .distributed import evaluate_ray

        res = evaluate_ray(**kw, address=a.ray or None)
    elif sys.stderr.isatty():  # a progress bar for people, nothing for scripts
        from rich.progress import Progress

        with Progress(transient=True) as bar:
            task = bar.add_task(f"evaluate {a.policy}", total=a.episodes)
            res = evaluate(**kw, progress=lambda i, n: bar.update(task, completed=i))
    else:
        res = evaluate(**kw)
    print(json.dumps(res) if a.json else format_report(res))
    return 0


def _cmd_train(a: argparse.Namespace) -> int:
    if a.algo == "agent":
        from .agent.train import cli_train_agent

        return cli_train_agent(a)
    from .train import cli_train

    return cli_train(a)


def _cmd_reproduce(a: argparse.Namespace) -> int:
    from .experiments import cli_reproduce

    return cli_reproduce(a)


def _cmd_perceive(a: argparse.Namespace) -> int:
    from .perception import cli_perceive

    return cli_perceive(a)


def _cmd_sim(a: argparse.Namespace) -> int:
    from .sim import cli_sim

    return cli_sim(a)


def _cmd_import_esicup(a: argparse.Namespace) -> int:
    from .esicup import cli_import_esicup

    return cli_import_esicup(a)


def _positive(v: str) -> int:
    try:
        n = int(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{v!r} is not an integer") from None
    if n <= 0:
        raise argparse.ArgumentTypeError(f"{v!r} must be positive")
    return n


def _add_ray(sp: argparse.ArgumentParser) -> None:
    sp.add_argument(
        "--ray",
        nargs="?",
        const="",
        default=None,
        metavar="ADDRESS",
        help="run on Ray: a local instance, or the cluster at ADDRESS (auto, ray://HOST:PORT)",
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="orepack", description="Autonomous ore-packing lab.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name: str, fn: Callable[[argparse.Namespace], int], help: str):
        sp = sub.add_parser(name, help=help, description=help)
        sp.set_defaults(func=fn)
        return sp

    sp = add("lab", _cmd_lab, "Start the lab (FastAPI + Viser) on the embedded default models.")
    sp.add_argument(
        "--host", default="127.0.0.1", help="bind address (not loopback: a token is asked for)"
    )
    sp.add_argument("--port", type=int, default=8000)
    sp.add_argument("--viser-port", type=int, default=8080)
    sp.add_argument(
        "--data-dir",
        default=None,
        help="user library and leaderboard folder (default: the user's data folder)",
    )
    sp.add_argument("--token", default=None, help="access token (default: a random one)")
    sp.add_argument(
        "--no-token", action="store_true", help="no token even off loopback (anyone may use it)"
    )
    sp.add_argument(
        "--allowed-host",
        action="append",
        default=None,
        metavar="NAME",
        help="also answer to this Host name (repeatable; '*' any)",
    )

    sp = add("evaluate", _cmd_evaluate, "Evaluate a policy over seeded episodes.")
    sp.add_argument("--policy", required=True, help="policy name or checkpoint path")
    sp.add_argument("--library", required=True, help="sample library name or JSON file")
    sp.add_argument("--instance", default=None)
    sp.add_argument("--bin", default=None, help="LxW")
    sp.add_argument("--mode", choices=["op1s", "op2s"], default="op1s")
    sp.add_argument("--episodes", type=_positive, default=100)
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--json", action="store_true")
    sp.add_argument(
        "--search", type=int, default=0, help="agent only: decision-time search over the top N"
    )
    _add_ray(sp)

    sp = add("train", _cmd_train, "Train a learner and write a checkpoint.")
    sp.add_argument(
        "--algo",
        required=True,
        choices=["mwrl", "ppo", "dqn", "ddqn", "dueling", "qlearning", "agent"],
    )
    sp.add_argument("--mode", choices=["op1s", "op2s"], required=True)
    sp.add_argument("--library", required=True)
    sp.add_argument("--instance", default=None)
    sp.add_argument("--bin", default=None)
    sp.add_argument("--steps", type=_positive, default=50_000)
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--device", choices=["cpu", "cuda", "auto"], default="auto")
    sp.add_argument("--out", required=True)
    sp.add_argument("--init", default=None, help="start from this checkpoint (fine-tuning)")
    _add_ray(sp)
    sp.add_argument("--workers", type=_positive, default=1, help="Ray rollout workers (--ray)")
    sp.add_argument(
        "--num-envs", type=_positive, default=None, help="parallel bins (default: the algorithm's)"
    )

    sp = add("reproduce", _cmd_reproduce, "Regenerate the paper's tables and figures.")
    sp.add_argument("--quick", action="store_true")
    sp.add_argument("--out", default="results")
    _add_ray(sp)

    sp = add("perceive", _cmd_perceive, "Turn a camera image into an ore or bin matrix.")
    sp.add_argument("image")
    sp.add_argument("--kind", choices=["ore", "bin"], required=True)
    sp.add_argument("--unit-mm", type=float, default=None)
    sp.add_argument("--marker-mm", type=float, default=None)
    sp.add_argument("--threshold", type=float, default=None)
    sp.add_argument("--bin", default=None, help="LxW (for --kind bin)")
    sp.add_argument("--json", action="store_true")
    sp.add_argument("--debug", default=None, help="write a debug PNG here")

    sp = add("sim", _cmd_sim, "Run the PyBullet arm packing episodes.")
    sp.add_argument("--library", default="library1")
    sp.add_argument("--instance", default="S-5-1")
    sp.add_argument("--policy", default="mwrl")
    sp.add_argument("--episodes", type=_positive, default=1)
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--json", action="store_true")
    sp.add_argument("--record", default=None, help="write PNG frames and a GIF here")
    sp.add_argument("--gui", action="store_true", help="open PyBullet's GUI (local use)")
    sp.add_argument("--bin", default=None, help="LxW (overrides the instance's bin)")
    sp.add_argument(
        "--max-steps", type=_positive, default=None, help="stop an episode after this many ores"
    )
    sp.add_argument(
        "--mode",
        choices=["op1s", "op2s"],
        default=None,
        help="default: what the policy plays, OP-1s first",
    )

    sp = add("import-esicup", _cmd_import_esicup, "Rasterize an ESICUP instance into a library.")
    sp.add_argument("file")
    sp.add_argument("--unit", type=float, required=True, help="instance units per cell")
    sp.add_argument("--out", required=True)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command != "lab":
        # The one place a command's torch threads are set (the process starts here). Decisions
        # and training steps are many small tensor ops: on shared cores a second OpenMP thread
        # only spin-waits (measured several times slower under load), and one thread keeps a
        # seeded training run reproducible. (The lab sets it itself once its ports are
        # checked, so a taken port fails fast.)
        import torch

        torch.set_num_threads(1)
    try:
        return int(args.func(args) or 0)
    except OrepackError as e:
        print(f"orepack {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
