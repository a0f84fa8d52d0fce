"""The ``dopcbf`` command line: one subcommand per module in :mod:`dopcbf_gym.commands`.

Each command module defines ``HELP`` (one line), ``DOCS`` (its page in ``docs/``), ``configure(parser)``
and ``run(args) -> int``.
"""

from __future__ import annotations

import argparse
import copy
import importlib
import os
import sys
from typing import Any

COMMANDS = {
    "benchmark": "dopcbf_gym.commands.benchmark",  # shielded vs unshielded agents (the main job)
    "train": "dopcbf_gym.commands.train",  # PPO with or without the filter
    "eval": "dopcbf_gym.commands.eval",  # one trained run on held-out roads
    "reproduce": "dopcbf_gym.commands.reproduce",  # the paper's experiments
    "perf": "dopcbf_gym.commands.perf",  # speed benchmarks (not the RL benchmark)
    "highway": "dopcbf_gym.commands.highway",  # the filter on highway-env traffic
    "quadrotor": "dopcbf_gym.commands.quadrotor",  # the four layers on the quadrotor in wind
    "sweep": "dopcbf_gym.commands.sweep",  # grids of jobs, locally or on Ray
    "stress": "dopcbf_gym.commands.stress",  # the filter against adversarial roads, agents and leaders
}


def _available() -> dict[str, Any]:
    mods = {}
    for name, path in COMMANDS.items():
        try:
            mods[name] = importlib.import_module(path)
        except ModuleNotFoundError as exc:
            if exc.name != path:  # a real missing dependency inside the module
                raise
    return mods


DEBUG_HELP = "show the full traceback of an error (before or after the command)"


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions as written; every option's default appended as ``(default: ...)``.

    An option whose help already says what its default is (``default`` in the text) is left as
    written; so are flags (``store_true``) and options without a default. Lists print as
    ``a b c``, the way they are typed.
    """

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (
            action.nargs == 0  # flags, --help, --version
            or default is None
            or default is argparse.SUPPRESS
            or (isinstance(default, (list, tuple)) and not default)
            or "default" in text.lower()
        ):
            return text
        return f"{text} (default: %(default)s)"

    def _expand_help(self, action: argparse.Action) -> str:
        if isinstance(action.default, (list, tuple)):
            action = copy.copy(action)
            action.default = " ".join(map(str, action.default))
        return super()._expand_help(action)


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` that rejects an unknown option by name, with the closest valid spelling.

    Plain argparse reads ``dopcbf eval --roadz 3 DIR`` as the run directory ``3`` and then complains
    about ``--roadz DIR``; this parser first checks every option-like word of its own part of the
    command line (the subcommand's words belong to the subcommand's parser) and reports
    ``unknown option --roadz (did you mean --roads?)``. Unique prefixes (``--road``) stay allowed, as
    in argparse.
    """

    def parse_known_args(self, args=None, namespace=None):
        words = list(sys.argv[1:] if args is None else args)
        self._check_options(words)
        return super().parse_known_args(words, namespace)

    def _check_options(self, words: list[str]) -> None:
        import difflib
        import re

        options = sorted({s for a in self._actions for s in a.option_strings})
        has_commands = any(isinstance(a, argparse._SubParsersAction) for a in self._actions)
        for word in words:
            if word == "--":
                return
            if not word.startswith("-") or word == "-" or re.fullmatch(r"-\d+(\.\d*)?([eE][-+]?\d+)?|-\.\d+", word):
                if has_commands:
                    return  # the command: the words after it are its parser's
                continue  # a positional argument or an option's value
            name = word.split("=", 1)[0]
            if name in options or (name.startswith("--") and [o for o in options if o.startswith(name)]):
                continue
            close = difflib.get_close_matches(name, options, n=1, cutoff=0.6)
            self.error(f"unknown option {name}" + (f" (did you mean {close[0]}?)" if close else ""))


def build_parser() -> argparse.ArgumentParser:
    from dopcbf_gym import __version__

    parser = Parser(
        prog="dopcbf",
        description="dopcbf-gym: DOp-CBF safety filter for Gymnasium",
        epilog="docs: README.md; each command's --help names its page in docs/",
        formatter_class=HelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"dopcbf-gym {__version__}")
    parser.add_argument("--debug", action="store_true", help=DEBUG_HELP)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    for name, mod in _available().items():
        p = sub.add_parser(
            name, help=mod.HELP, description=mod.HELP, epilog=f"docs: {mod.DOCS}", formatter_class=HelpFormatter
        )
        mod.configure(p)
        # --debug after the command too (SUPPRESS: absent, it leaves the main parser's False alone)
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=DEBUG_HELP)
        p.set_defaults(_run=mod.run)
    return parser


def _expected_errors() -> tuple[type[BaseException], ...]:
    """Errors a user can cause (bad values, files, YAML, an optional extra not installed): one line on stderr,
    no traceback."""
    errors: tuple[type[BaseException], ...] = (ValueError, TypeError, OSError, KeyError, ImportError)
    try:
        import yaml

        errors += (yaml.YAMLError,)
    except ImportError:  # pragma: no cover - pyyaml is a dependency
        pass
    return errors


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    # a command is a batch job (its workers inherit this): kernels compile first rather than run interpreted
    # meanwhile, which suits an interactive first step, not a study of many rows (dopcbf_gym._compiling)
    jit = os.environ.get("DOPCBF_JIT")
    os.environ["DOPCBF_JIT"] = jit or "eager"
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt as exc:
        if args.debug:
            raise
        print(f"dopcbf {args.command}: interrupted" + (f": {exc}" if str(exc) else ""), file=sys.stderr)
        return 130
    except _expected_errors() as exc:
        if args.debug:
            raise
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"dopcbf {args.command}: error: {msg} (--debug shows the traceback)", file=sys.stderr)
        return 2
    finally:
        if jit is None:
            os.environ.pop("DOPCBF_JIT", None)


if __name__ == "__main__":
    sys.exit(main())
