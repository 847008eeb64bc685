"""The ``workbench`` command.

``workbench list``
    Studies, the thesis tables and figures each regenerates, rough run times.
``workbench reproduce [STUDY ... | all] [--quick] [--seed N] [--out DIR] [--spawn]``
    Run studies; each writes ``DIR/<study>/{result.json, table.md, *.png, recording.rrd}``.
``workbench identify PLANT --data FILE.csv [--json OUT] ...``
    Identify a plant from a record; ``PLANT`` is torsional, stribeck, gms or mr-damper
    (:mod:`workbench.commands`: one module a subcommand, each with its own flags).
``workbench tune ift ...``, ``workbench simulate friction|suspension ...``
    Iterative feedback tuning on a virtual rig; closed-loop simulations.

Exit codes (:mod:`workbench.errors`): 0 success (an identification converged and validated), 1 a result
exists but is not validated or did not converge, 2 bad input (one line naming the field, nothing
written), 70 an internal error (one line; the traceback goes to a log file), 130 Ctrl-C, 143 SIGTERM.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import signal
import sys
import tempfile
import time
import traceback
from pathlib import Path

from workbench.commands._argtypes import seed as _seed
from workbench.errors import (
    EXIT_BAD_INPUT,
    EXIT_INTERNAL,
    EXIT_INTERRUPTED,
    EXIT_TERMINATED,
    InputError,
    Terminated,
)

# One module per subcommand: ``HELP`` (one line), ``configure(parser)`` and ``run(args) -> int``.
SUBCOMMANDS = {
    "identify": {
        "torsional": "workbench.commands.identify_torsional",
        "stribeck": "workbench.commands.identify_stribeck",
        "gms": "workbench.commands.identify_gms",
        "mr-damper": "workbench.commands.identify_mr_damper",
    },
    "tune": {"ift": "workbench.commands.tune_ift"},
    "simulate": {
        "friction": "workbench.commands.simulate_friction",
        "suspension": "workbench.commands.simulate_suspension",
    },
}
GROUP_HELP = {
    "identify": ("identify a plant from measured data", "plant"),
    "tune": ("tune a controller by iterative feedback tuning on a virtual rig", "algorithm"),
    "simulate": ("simulate a controlled plant and report its tracking errors", "system"),
}


class _Parser(argparse.ArgumentParser):
    owners: dict[str, list[str]] = {}  # flag -> the subcommands that have it (set by build_parser)

    def error(self, message):  # one line and exit code 2, like every other bad input
        # argparse prefixes "argument --flag: " to type errors that name their flag already
        message = re.sub(r"^argument (\S+): (?=\1\b)", "", message)
        if message.startswith("unrecognized arguments:"):
            flags = [word for word in message.split()[2:] if word.startswith("--")]
            known = [f"{flag} belongs to {' and '.join(repr(o) for o in self.owners[flag])}"
                     for flag in flags if flag in self.owners]
            if known:
                message += f" ({'; '.join(known)})"
        raise InputError(message)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for the documentation and tests)."""
    parser = _Parser(prog="workbench", description="Identification, iterative tuning and adaptive control "
                     "of mechanical systems: regenerates the thesis' tables and figures.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sub.add_parser("list", help="list the studies and what they regenerate")

    rep = sub.add_parser("reproduce", help="run studies and write their results")
    rep.add_argument("studies", nargs="*", default=["all"], metavar="STUDY", help="study names, or 'all' (default)")
    rep.add_argument("--quick", action="store_true", help="reduced settings, each study under ~20 s")
    rep.add_argument("--seed", type=_seed, default=0, help="seed of every random draw (default 0)")
    rep.add_argument("--out", type=Path, default=Path("logs"), help="output folder (default logs/)")
    rep.add_argument("--spawn", action="store_true", help="also stream each recording to a Rerun viewer")

    owners: dict[str, list[str]] = {}
    for group, modules in SUBCOMMANDS.items():
        help_text, dest = GROUP_HELP[group]
        choices = sub.add_parser(group, help=help_text).add_subparsers(dest=dest, required=True, parser_class=_Parser)
        for name, module in modules.items():
            command = importlib.import_module(module)
            subparser = choices.add_parser(name, help=command.HELP, description=command.HELP)
            command.configure(subparser)
            for flag in subparser._option_string_actions:
                if flag.startswith("--") and flag != "--help":
                    owners.setdefault(flag, []).append(f"{group} {name}")
    parser.owners = owners
    return parser


def _list() -> int:
    from studies import REGISTRY

    width = max(len(name) for name in REGISTRY)
    for info in REGISTRY.values():
        print(f"{info.name:<{width}}  {info.title}")
        print(f"{'':<{width}}  regenerates: {', '.join(info.regenerates)}")
        print(f"{'':<{width}}  run time: {info.runtime_full} full, {info.runtime_quick} with --quick")
    return 0


def _reproduce(args) -> int:
    from studies import REGISTRY
    from studies._common import run_study

    from workbench.outputs import check_output

    unknown = [n for n in args.studies if n != "all" and n not in REGISTRY]
    if unknown:
        raise InputError(f"unknown study {', '.join(map(repr, unknown))}; known: {', '.join(REGISTRY)} (or 'all')")
    names = list(REGISTRY) if "all" in args.studies else list(dict.fromkeys(args.studies))
    check_output(args.out, "--out", kind="folder")
    for name in names:
        info = REGISTRY[name]
        print(f"running {name} ({'quick' if args.quick else 'full'}, seed {args.seed}): {info.title}", file=sys.stderr)
        folder = run_study(name, info.title, list(info.regenerates), info.load_run(), args.out, args.seed,
                           args.quick, spawn=args.spawn)
        print(f"{name}: wrote {folder}/ (result.json, table.md, figures, recording.rrd)")
    return 0


def _run(args) -> int:
    if args.command == "list":
        return _list()
    if args.command == "reproduce":
        return _reproduce(args)
    _, dest = GROUP_HELP[args.command]
    return importlib.import_module(SUBCOMMANDS[args.command][getattr(args, dest)]).run(args)


def _internal_error_log(error: BaseException) -> Path | None:
    """Write the traceback of ``error`` to a log file; its path, or None where nothing can be written."""
    folder = Path(os.environ.get("WORKBENCH_LOG_DIR") or Path(tempfile.gettempdir()) / "workbench")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"crash-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}.log"
        path.write_text(f"workbench {' '.join(sys.argv[1:])}\n\n"
                        + "".join(traceback.format_exception(type(error), error, error.__traceback__)))
        return path
    except OSError:
        return None


def _on_sigterm(signum, frame):
    raise Terminated()


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``workbench`` console script; returns the exit code (module notes)."""
    previous = None
    try:
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:  # not the main thread: leave the handler alone
        pass
    try:
        return _run(build_parser().parse_args(argv))
    except InputError as error:
        print(f"workbench: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("workbench: interrupted (Ctrl-C); nothing half-written was left", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Terminated:
        print("workbench: terminated (SIGTERM); nothing half-written was left", file=sys.stderr)
        return EXIT_TERMINATED
    except Exception as error:  # noqa: BLE001 - the last resort: one line, the traceback in a file
        log = _internal_error_log(error)
        where = f"; the traceback is in {log}" if log else ""
        print(f"workbench: internal error: {type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}"
              f"{where}; please report it", file=sys.stderr)
        return EXIT_INTERNAL
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
