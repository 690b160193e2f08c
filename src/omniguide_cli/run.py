"""`run <pkg> <exe> [args...]`: `ros2 run` without ros2cli.

The executable is found the way ros2 run finds it: under ``<prefix>/lib/<pkg>/`` of the package's
ament prefix (ament_index_python.get_package_prefix, i.e. AMENT_PREFIX_PATH from
install/setup.sh), any executable file of that name. It is then exec'd in place of this process
(``os.execv``), with every argument passed through untouched (``--ros-args ...`` included): the
node keeps this process's pid, so SIGINT/SIGTERM sent to the verb reach the node itself, and
the exit status is the node's own.
"""
from __future__ import annotations

import argparse
import difflib
import os
import shlex
import shutil
import sys
from pathlib import Path

from .graph_util import GraphError


class RunError(GraphError):
    """The package or executable asked for is not in the ament index."""


def package_prefix(package: str) -> Path:
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix, get_packages_with_prefixes
    if not os.environ.get("AMENT_PREFIX_PATH"):
        raise RunError(f"cannot look up package '{package}': AMENT_PREFIX_PATH is not set "
                       "(source install/setup.sh; ./omniguide does it)")
    try:
        return Path(get_package_prefix(package))
    except (PackageNotFoundError, ValueError):
        close = difflib.get_close_matches(package, sorted(get_packages_with_prefixes()), n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise RunError(f"package '{package}' not found{hint}") from None


def list_executables(package: str) -> dict[str, Path]:
    """name -> path of every executable file under <prefix>/lib/<package>/ (as ros2 run sees them)."""
    lib = package_prefix(package) / "lib" / package
    found: dict[str, Path] = {}
    if lib.is_dir():
        for dirpath, dirnames, filenames in os.walk(lib):
            dirnames[:] = sorted(d for d in dirnames if d != "__pycache__")
            for name in sorted(filenames):
                path = Path(dirpath, name)
                if os.access(path, os.X_OK):
                    found.setdefault(name, path)
    return found


def find_executable(package: str, executable: str) -> Path:
    executables = list_executables(package)
    if executable in executables:
        return executables[executable]
    listing = ", ".join(sorted(executables)) or "none"
    raise RunError(f"package '{package}' has no executable '{executable}'; its executables: {listing}")


def command_line(package: str, executable: str, args: list[str], prefix: str | None = None) -> list[str]:
    """The argv that runs ``executable`` of ``package`` (optionally under a prefix command)."""
    cmd = [str(find_executable(package, executable)), *args]
    if prefix:
        cmd = [*shlex.split(prefix), *cmd]
    return cmd


def exec_command(cmd: list[str]) -> None:
    """Replace this process by ``cmd`` (never returns)."""
    program = cmd[0] if os.sep in cmd[0] else (shutil.which(cmd[0]) or cmd[0])
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        os.execv(program, cmd)
    except OSError as exc:
        raise RunError(f"cannot execute {cmd[0]}: {exc.strerror}") from exc


def _cmd_run(args: argparse.Namespace, extra: list[str]) -> int:
    # parse_known_args may set aside unknown options; they belong to the executable as well.
    exec_command(command_line(args.package, args.executable, [*args.argv, *extra], args.prefix))
    return 0  # not reached


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``run <pkg> <exe> [args...]`` (sets passthrough=True: extra args go to the node)."""
    p = subparsers.add_parser("run", help="run an executable of a package (like ros2 run)")
    p.add_argument("--prefix", help="a command to run the executable under, e.g. 'gdb -ex run --args'")
    p.add_argument("package")
    p.add_argument("executable")
    p.add_argument("argv", nargs=argparse.REMAINDER, help="passed to the executable as they are")
    p.set_defaults(func=_cmd_run, passthrough=True)
    return p


def main(argv: list[str] | None = None) -> int:
    """Standalone entry (python -m omniguide_cli.run ...), the same verb as ./omniguide run."""
    parser = argparse.ArgumentParser(prog="omniguide")
    add_parser(parser.add_subparsers(dest="verb", required=True))
    args, extra = parser.parse_known_args(["run", *(sys.argv[1:] if argv is None else argv)])
    try:
        return int(args.func(args, extra) or 0)
    except ValueError as exc:
        print(f"omniguide run: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
