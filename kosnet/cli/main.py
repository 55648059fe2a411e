"""The ``kosnet`` command: a thin dispatcher over one module per sub-command.

Each sub-command lives in ``kosnet/cli/<name>.py`` (or elsewhere, see ``_COMMANDS``) and provides
``add_arguments(parser)`` and ``run(args) -> int``. Modules are imported only when their command runs,
so ``kosnet --help`` stays fast and ``kosnet fuse`` never imports torch.

Errors: any :class:`~kosnet.errors.KosnetError` (bad input), bad arguments (argparse) or ``OSError``
becomes a one-line ``kosnet <cmd>: error: ...`` on stderr and exit status 2; Ctrl-C exits with 130.
SIGTERM (``kill``, ``timeout``, a job scheduler) is handled like Ctrl-C, so the same clean-up runs
(temporary files removed, worker processes ended), and exits with 143. Any other exception is a
bug: one line ``kosnet <cmd>: internal error: ...`` and exit status 1 (with ``--verbose`` the
traceback is logged too). Messages are folded onto one line, whatever the library
text that they quote (torch, trimesh) looks like.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import os
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from typing import NoReturn

from kosnet import __version__
from kosnet.errors import KosnetError

__all__ = ["main", "build_parser", "one_line", "Terminated"]

# name -> (module, one-line help)
_COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("kosnet.cli.demo", "end to end: render a multi-camera scene, detect, fuse, report"),
    "render": ("kosnet.cli.render", "render a domain-randomised synthetic BOP dataset with KOS labels"),
    "train": ("kosnet.train.cli", "train KOSNet or the DOPE baseline on a BOP dataset"),
    "predict": ("kosnet.cli.predict", "run a network on one image: a kos-detections/1 document"),
    "eval": ("kosnet.cli.eval", "ADD/ADI AUC and calibration on a BOP dataset"),
    "uncertainty": ("kosnet.cli.uncertainty", "finite-difference information and angle spreads for one pose"),
    "fuse": ("kosnet.cli.fuse", "multi-view fusion of kos-detections/1 documents with GTSAM"),
    "track": ("kosnet.cli.track", "track objects through a JSON Lines sequence of detections"),
}


def _load(name: str):  # noqa: ANN202
    module_name, _ = _COMMANDS[name]
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        if err.name and err.name.startswith("kosnet"):
            raise KosnetError(
                f"the '{name}' command is not available in this build ({err.name} is missing)"
            ) from None
        raise


def one_line(text: object) -> str:
    """``text`` folded onto one line (library messages may span several)."""
    return " ".join(part.strip() for part in str(text).splitlines() if part.strip())


class _OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line on stderr (``--help`` still prints the usage)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {one_line(message)} (see {self.prog} --help)\n")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The top-level parser; only ``command``'s own arguments are loaded (all names are listed)."""
    parser = _OneLineParser(
        prog="kosnet",
        description="KOSNet: probabilistic 6D object pose estimation and GTSAM fusion.",
    )
    parser.add_argument("--version", action="version", version=f"kosnet {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details to stderr")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in _COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == command:
            _load(name).add_arguments(p)
    return parser


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the main thread is, so that every ``except BaseException`` clean-up and
    ``finally`` on the way out runs as for Ctrl-C."""


def _raise_terminated(signum: int, frame: object) -> NoReturn:
    raise Terminated


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers can only be set from the main thread
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``kosnet`` console script. Returns the exit status."""
    with _sigterm_as_interrupt():
        return _main(argv)


def _main(argv: Sequence[str] | None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in args_list if a in _COMMANDS), None)
    try:
        parser = build_parser(command)
        args = parser.parse_args(args_list)
        logging.basicConfig(
            level=logging.INFO if args.verbose else logging.WARNING,
            format="%(levelname)s %(name)s: %(message)s",
        )
        if args.command is None:
            parser.print_help()
            return 0
        return int(_load(args.command).run(args) or 0)
    except KosnetError as err:
        print(one_line(f"kosnet {command or ''}: error: {err}".replace("  ", " ")), file=sys.stderr)
        return 2
    except BrokenPipeError:
        # `kosnet ... | head`: the reader went away; exit quietly like other command-line tools.
        try:
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - keeps the interpreter's final flush quiet
        except OSError:
            pass
        return 0
    except OSError as err:
        text = f"kosnet {command or ''}: error: {err.strerror or err}: {err.filename or ''}".rstrip(": ")
        print(one_line(text), file=sys.stderr)
        return 2
    except Terminated:
        print(f"kosnet {command or ''}: terminated", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f"kosnet {command or ''}: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # noqa: BLE001 - the last line of defence: a bug, reported in one line
        logging.getLogger("kosnet").info("internal error", exc_info=True)  # shown with -v
        print(
            one_line(
                f"kosnet {command or ''}: internal error (a bug; please report it, -v logs the traceback): "
                f"{type(err).__name__}: {err}"
            ),
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
