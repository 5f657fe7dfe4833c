"""The ``orepack`` command (contract in docs/architecture.md: scripts and checks call it; its
verbs: ``orepack --help``; the README shows each in use).

Each verb parses its options here and calls one library function; bad input (an
:class:`~orepack.errors.OrepackError`, or an option value argparse refuses) prints one line
naming what is wrong and exits with 2.

Why this file is long: it is the one parser of every verb (lab, evaluate, train, reproduce,
perceive, sim, import-esicup), each option's help and type check in one place, so that
``orepack --help`` and the docs agree; the verbs' work is in the library, one call each.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence

from . import __version__
from .errors import OrepackError

__all__ = ["main", "build_parser"]


def _cmd_lab(a: argparse.Namespace) -> int:
    from orepack_lab.main import run_lab

    return run_lab(
        host=a.host,
        port=a.port,
        viser_port=a.viser_port,
        data_dir=a.data_dir,
        token=a.token,
        no_token=a.no_token,
        allowed_hosts=a.allowed_host,
    )


def _search_options(a: argparse.Namespace) -> dict | None:
    """The agent's search settings given on the command line (None: the defaults)."""
    opts: dict = {}
    if a.rollouts is not None:
        opts["rollouts"] = a.rollouts
    if a.horizon is not None:
        opts["horizon"] = a.horizon
    if opts and not a.search:
        raise OrepackError("--rollouts and --horizon set the search: give --search N too")
    return opts or None


def _horizon(v: str) -> int | str:
    from .agent.policy import parse_horizon

    try:
        return parse_horizon(v)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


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
        search_options=_search_options(a),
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
    if (a.finetune or a.expert) and a.algo != "agent":
        raise OrepackError(f"--{'finetune' if a.finetune else 'expert'} is for --algo agent only")
    if a.finetune and a.expert:
        raise OrepackError("--finetune and --expert are two recipes: give one")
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


# ---------------------------------------------------------------------------- option types


def _int(v: str) -> int:
    try:
        return int(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{v!r} is not an integer") from None


def _positive(v: str) -> int:
    n = _int(v)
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


def _seed(v: str) -> int:
    n = _int(v)
    if not 0 <= n < 2**32:
        raise argparse.ArgumentTypeError(f"{v!r} must be an integer from 0 to 2**32 - 1")
    return n


def _port(v: str) -> int:
    n = _int(v)
    if not 0 <= n <= 65535:
        raise argparse.ArgumentTypeError(f"{v!r} is not a port (0 to 65535; 0: any free port)")
    return n


class _Help(argparse.HelpFormatter):
    """Every option's help ends with its default (when it has one and the text does not name
    it already)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        h = action.help or ""
        d = action.default
        if (
            "default" not in h
            and d is not None
            and d is not False
            and d != argparse.SUPPRESS
            and action.option_strings
            and action.nargs != 0
        ):
            h += " (default: %(default)s)"
        return h


class _Parser(argparse.ArgumentParser):
    """argparse's own errors (a bad option value) as one line and exit status 2."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


# ---------------------------------------------------------------------------- the parser

_LIBRARY_HELP = (
    "a sample library (library1, library2, generalization, esicup_blaz1, esicup_fu, "
    "esicup_jakobs2, esicup_shapes0, esicup_swim) or a library JSON file"
)
_MODE_HELP = "op1s: the agent sees the current ore; op2s: the next ore too"


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="orepack",
        description="Autonomous ore-packing lab: policies, training, perception, the PyBullet "
        "arm, the paper's experiments and the interactive lab.",
        epilog="Run 'orepack COMMAND --help' for a command's options.",
        formatter_class=_Help,
    )
    p.add_argument("--version", action="version", version=f"orepack {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name: str, fn: Callable[[argparse.Namespace], int], help: str, epilog: str = ""):
        sp = sub.add_parser(
            name, help=help, description=help, epilog=epilog or None, formatter_class=_Help
        )
        sp.set_defaults(func=fn)
        return sp

    sp = add(
        "lab",
        _cmd_lab,
        "Start the lab (FastAPI pages and REST API + the Viser 3D view) on the embedded "
        "default models.",
    )
    sp.add_argument(
        "--host", default="127.0.0.1", help="bind address (not loopback: a token is asked for)"
    )
    sp.add_argument("--port", type=_port, default=8000, help="web port (0: any free port)")
    sp.add_argument("--viser-port", type=_port, default=8080, help="Viser port (0: any free port)")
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
    sp.add_argument(
        "--policy",
        default="mwrl",
        help="random, bottom-left, greedy-contact, greedy-reward, lookahead (op2s), "
        "lookahead-contact (op2s), expectimax-contact, agent (the after-state agent), mwrl, ppo "
        "(the paper's embedded models), toledo, albano (offline planners), toledo-seq, "
        "albano-seq (the paper's sequence protocol), or a checkpoint NAME.json",
    )
    sp.add_argument("--library", required=True, help=_LIBRARY_HELP)
    sp.add_argument(
        "--instance",
        default=None,
        help="instance id, e.g. S-5-1 (default: the library's whole pool in its default bin)",
    )
    sp.add_argument("--bin", default=None, help="bin size LxW (default: the instance's bin)")
    sp.add_argument("--mode", choices=["op1s", "op2s"], default="op1s", help=_MODE_HELP)
    sp.add_argument("--episodes", type=_positive, default=100, help="seeded episodes to play")
    sp.add_argument(
        "--seed", type=_seed, default=0, help="first episode seed (episodes use seed, seed+1, ...)"
    )
    sp.add_argument("--json", action="store_true", help="print one JSON object")
    sp.add_argument(
        "--search",
        type=int,
        default=0,
        help="agent only: decision-time rollout search over its top N candidates, each "
        "played out by greedy-contact on 8 sampled ore futures shared by all (0: none; "
        "docs/agent.md)",
    )
    sp.add_argument(
        "--rollouts",
        type=_positive,
        default=None,
        help="with --search: sampled ore futures per candidate (default 8)",
    )
    sp.add_argument(
        "--horizon",
        type=_horizon,
        default=None,
        help="with --search: placements per playout, 'end' (to the end of the episode) or "
        "'auto' (the default: to the end on bins of up to 4096 cells, 6 placements on larger)",
    )
    _add_ray(sp)

    sp = add(
        "train",
        _cmd_train,
        "Train a learner and write a checkpoint, a CSV log and the learning curve.",
        epilog="After training it plays the network greedily (20 seeded episodes each) on "
        "every instance of the library at the training bin (library1: all eight), else on "
        "the training instance, and prints the results as a JSON block; --no-eval skips "
        "that.",
    )
    sp.add_argument(
        "--algo",
        required=True,
        choices=["mwrl", "ppo", "dqn", "ddqn", "dueling", "qlearning", "agent"],
        help="mwrl (OP-1s), ppo (OP-2s), the DQN family, or agent (the after-state agent, "
        "cloned from search with DAgger: docs/agent.md)",
    )
    sp.add_argument("--mode", choices=["op1s", "op2s"], required=True, help=_MODE_HELP)
    sp.add_argument("--library", required=True, help=_LIBRARY_HELP)
    sp.add_argument(
        "--instance", default=None, help="train on this instance (default: the whole pool)"
    )
    sp.add_argument("--bin", default=None, help="bin size LxW (default: the instance's bin)")
    sp.add_argument("--steps", type=_positive, default=50_000, help="environment steps")
    sp.add_argument("--seed", type=_seed, default=0, help="seeds everything")
    sp.add_argument(
        "--device",
        choices=["cpu", "cuda", "auto"],
        default="auto",
        help="auto: cuda when available",
    )
    sp.add_argument("--out", required=True, help="run folder (created)")
    sp.add_argument("--init", default=None, help="start from this checkpoint (fine-tuning)")
    sp.add_argument(
        "--finetune",
        action="store_true",
        help="agent only: PPO fine-tune on PD of --init (default: the embedded agent) for "
        "--steps env steps instead of cloning (docs/agent.md)",
    )
    sp.add_argument(
        "--expert",
        action="store_true",
        help="agent only: expert iteration from --init (default: the embedded agent): it "
        "learns from its own rollout search on generated libraries and library 1, --rounds "
        "rounds, resumable in --out; --ray runs the label generation on Ray (docs/agent.md)",
    )
    sp.add_argument(
        "--rounds", type=_positive, default=None, help="--expert: rounds (default: the recipe's)"
    )
    sp.add_argument(
        "--no-eval",
        dest="eval",
        action="store_false",
        help="skip the evaluation after training",
    )
    _add_ray(sp)
    sp.add_argument("--workers", type=_positive, default=1, help="Ray rollout workers (--ray)")
    sp.add_argument(
        "--num-envs", type=_positive, default=None, help="parallel bins (default: the algorithm's)"
    )

    sp = add(
        "reproduce",
        _cmd_reproduce,
        "Regenerate the paper's tables and figures on our libraries.",
        epilog="The full run takes about 74 minutes on 2 cores; --quick runs every table and "
        "figure on 4 episodes per cell, learners trained for a few hundred steps and short "
        "solver budgets (a few minutes; numbers marked as a smoke test). Finished cells are "
        "cached under OUT/cache/, so an interrupted run resumes.",
    )
    sp.add_argument(
        "--quick",
        action="store_true",
        help="the quick profile: the same tables and figures, smoke-test numbers",
    )
    sp.add_argument("--out", default="results", help="output folder")
    sp.add_argument(
        "--cached-only",
        action="store_true",
        help="compute nothing: the tables and figures from the cells cached so far (the "
        "missing ones are listed in the tables); earlier decision times are kept, new "
        "methods' measured",
    )
    sp.add_argument(
        "--methods",
        nargs="+",
        metavar="KEY",
        default=None,
        help="only these columns (their keys, e.g. dead-contact expectimax-dead), no ablation "
        "variants; the other columns' cells stay cached for a later whole run",
    )
    _add_ray(sp)

    sp = add(
        "perceive",
        _cmd_perceive,
        "Turn a camera image into an ore or bin matrix.",
        epilog="The matrix (or --json) goes to stdout, a summary line to stderr. Example photos: "
        "docs/figures/ore_photo.jpg (--kind ore --unit-mm 40 --marker-mm 50) and "
        "docs/figures/bin_photo.jpg (--kind bin --bin 10x12).",
    )
    sp.add_argument("image", help="photo file (PNG or JPEG)")
    sp.add_argument("--kind", choices=["ore", "bin"], required=True, help="what the photo shows")
    sp.add_argument(
        "--unit-mm",
        type=float,
        default=None,
        help="cell size in mm (--kind ore; required there)",
    )
    sp.add_argument(
        "--marker-mm",
        type=float,
        default=None,
        help="side of the ArUco 4x4_50 id-0 marker in mm (--kind ore; required there)",
    )
    sp.add_argument(
        "--threshold",
        type=float,
        default=None,
        help="ore: share of a cell the ore must cover; bin: share that must differ from the "
        "floor (default: the detector's, see docs/perception.md)",
    )
    sp.add_argument("--bin", default=None, help="floor size LxW in cells (--kind bin; required)")
    sp.add_argument("--json", action="store_true", help="print the contract JSON")
    sp.add_argument("--debug", default=None, help="write a debug image (PNG or JPEG) here")

    sp = add("sim", _cmd_sim, "Run the PyBullet arm packing episodes with its hand-eye camera.")
    sp.add_argument("--library", default="library1", help=_LIBRARY_HELP)
    sp.add_argument("--instance", default="S-5-1", help="instance id ('' for the whole pool)")
    sp.add_argument("--policy", default="mwrl", help="policy name or checkpoint (as in evaluate)")
    sp.add_argument("--episodes", type=_positive, default=1, help="seeded episodes to run")
    sp.add_argument("--seed", type=_seed, default=0, help="first episode seed")
    sp.add_argument("--json", action="store_true", help="print one JSON object")
    sp.add_argument("--record", default=None, help="write PNG frames and a GIF into this folder")
    sp.add_argument("--gui", action="store_true", help="open PyBullet's GUI (local use)")
    sp.add_argument("--bin", default=None, help="bin size LxW (default: the instance's bin)")
    sp.add_argument(
        "--max-steps",
        type=_positive,
        default=None,
        help="stop an episode after this many ores (default: when no ore fits)",
    )
    sp.add_argument(
        "--mode",
        choices=["op1s", "op2s"],
        default=None,
        help="default: what the policy plays, OP-1s first",
    )

    sp = add("import-esicup", _cmd_import_esicup, "Rasterize an ESICUP instance into a library.")
    sp.add_argument("file", help="ESICUP instance JSON (e.g. sample_libraries/esicup/fu.json)")
    sp.add_argument("--unit", type=float, required=True, help="instance units per cell")
    sp.add_argument("--out", required=True, help="library JSON to write")
    return p


def _one_line(e: Exception) -> str | None:
    """A settings error (pydantic's ValidationError, e.g. from an OREPACK_* variable) in one
    line, or None for anything else."""
    if type(e).__name__ != "ValidationError" or not hasattr(e, "errors"):
        return None
    errs = e.errors()
    if not errs:
        return str(e).splitlines()[0]
    first = errs[0]
    where = ".".join(str(x) for x in first.get("loc", ())) or "settings"
    more = f" (and {len(errs) - 1} more)" if len(errs) > 1 else ""
    return f"{where}: {first.get('msg', 'invalid')}{more}"


def _exit_now(status: int) -> None:
    """End the process with ``status`` at once. The interrupt has already gone up through every
    ``with`` and ``finally`` (files closed, caches renamed or their parts removed) and the
    atexit handlers run here (Ray's shutdown, temporary folders); what is skipped is the
    interpreter's teardown of every module, which takes 0.4 s after importing torch alone and
    1.4-2.4 s after a training run under load (measured with SIGINT on this machine)."""
    import atexit
    import os

    try:
        atexit._run_exitfuncs()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(status)


def _by_interrupt(e: BaseException) -> bool:
    """Whether ``e`` was raised by a KeyboardInterrupt (one in its chain of causes)."""
    seen: set[int] = set()
    cur: BaseException | None = e
    while cur is not None and id(cur) not in seen:
        if isinstance(cur, KeyboardInterrupt):
            return True
        seen.add(id(cur))
        cur = cur.__cause__ or cur.__context__
    return False


def _interrupted(command: str, argv: Sequence[str] | None) -> int:
    print(f"{command}: interrupted", file=sys.stderr)
    if argv is None:
        _exit_now(130)
    return 130


def main(argv: Sequence[str] | None = None) -> int:
    """Run one verb; its exit status (2: bad input; 130: stopped by Ctrl-C, which every verb
    honours at once: the solvers' waits included, and the caches written beside and renamed,
    so a stopped run leaves no half file). Called as the command (``argv`` None), an interrupt
    ends the process at once (:func:`_exit_now`); called with ``argv``, main returns 130."""
    command = "orepack"
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        command = f"orepack {args.command}"
        if args.command != "lab":
            # The one place a command's torch threads are set (the process starts here).
            # Decisions and training steps are many small tensor ops: on shared cores a
            # second OpenMP thread only spin-waits (measured several times slower under load),
            # and one thread keeps a seeded training run reproducible. (The lab sets it
            # itself, in app.lab.Lab.start once its ports are checked, so a taken port fails
            # fast: settings.torch_threads.)
            import torch

            torch.set_num_threads(1)
        return int(args.func(args) or 0)
    except OrepackError as e:
        print(f"{command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return _interrupted(command, argv)
    except Exception as e:
        if _by_interrupt(e):  # numba's compiled loops hand Ctrl-C on as a SystemError
            return _interrupted(command, argv)
        line = _one_line(e)
        if line is None:
            raise
        print(f"{command}: error: {line}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
