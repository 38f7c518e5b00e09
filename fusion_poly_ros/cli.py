"""The ``fusion-poly`` command line: subcommands are discovered from a package of modules."""
from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence
from types import ModuleType

from fusion_poly_ros import __version__
from fusion_poly_ros.errors import UserError

PROG = "fusion-poly"
COMMANDS_PACKAGE = "fusion_poly_ros.commands"
_PROTOCOL = ("NAME", "HELP", "add_arguments", "run")


def discover_commands(package: str = COMMANDS_PACKAGE) -> dict[str, ModuleType]:
    """Import every public module of ``package`` and return them keyed by their ``NAME``.

    Raises RuntimeError naming the module when one misses part of the protocol or
    reuses another module's NAME.
    """
    pkg = importlib.import_module(package)
    commands: dict[str, ModuleType] = {}
    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{package}.{info.name}")
        _check_protocol(module)
        if module.NAME in commands:
            other = commands[module.NAME].__name__
            raise RuntimeError(f"{module.__name__}: command name {module.NAME!r} already used by {other}")
        commands[module.NAME] = module
    return commands


def _check_protocol(module: ModuleType) -> None:
    missing = [attr for attr in _PROTOCOL if not hasattr(module, attr)]
    if missing:
        raise RuntimeError(f"{module.__name__}: command module lacks {', '.join(missing)}")


def build_parser(commands: dict[str, ModuleType]) -> argparse.ArgumentParser:
    """Top-level parser with one subparser per command module."""
    parser = argparse.ArgumentParser(
        prog=PROG, description="Fusion-Poly LiDAR-camera 3D multi-object tracking tools.")
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, module in commands.items():
        cmd = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(cmd)
        cmd.set_defaults(_module=module)
    return parser


def main(argv: Sequence[str] | None = None, package: str = COMMANDS_PACKAGE) -> int:
    """Parse ``argv`` (default: sys.argv[1:]), run the chosen command and return its exit status."""
    parser = build_parser(discover_commands(package))
    args = parser.parse_args(argv)
    try:
        return int(args._module.run(args) or 0)
    except UserError as exc:
        print(f"{PROG} {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG} {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
