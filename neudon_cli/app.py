"""Entry point. Each subcommand lives in `neudon_cli/commands/<name>.py` with a `register(app, bench)`.

User errors (`NeudonError`) become one red line and exit code 2; operating-system I/O failures (a full disk,
a read-only folder, a missing permission) one line and exit code 3; Ctrl-C exits 130 (commands that write
checkpoints save one first).
"""

from __future__ import annotations

import importlib
import os
import pkgutil
import sys
import traceback
from pathlib import Path

import typer

try:  # typer >= 0.20 vendors click
    from typer._click import exceptions as _click
except ImportError:  # pragma: no cover
    from click import exceptions as _click

from rich.markup import escape

from neudon_cli import commands
from neudon_core.errors import NeudonError
from neudon_core.progress import console

IO_EXIT = 3  # an OSError: the input was fine, the file system refused (README: exit codes)
INTERNAL_EXIT = 70  # a bug in neudon (BSD sysexits' EX_SOFTWARE)

# Order fixes the order in `neudon --help`; any further module in commands/ is registered after these.
_ORDER = ("prepare", "fit", "mesh", "evaluate", "demo")


def build_app() -> typer.Typer:
    """The Typer app; choices and help that come from registries (presets) are read now."""
    app = typer.Typer(
        name="neudon",
        help="Posed photos to accurate meshes with an uncertainty-aware neural SDF (NeuDonatello).",
        no_args_is_help=True,
        pretty_exceptions_enable=False,
        add_completion=False,
        rich_markup_mode=None,  # help strings are plain text: "[default: ...]" must not vanish as markup
    )
    bench_app = typer.Typer(help="Benchmarks: speed, memory and quality, measured as ratios in one run.",
                            no_args_is_help=True, rich_markup_mode=None)
    app.add_typer(bench_app, name="bench")

    def _version(value: bool) -> None:
        if value:
            from neudon_core import __version__

            print(f"neudon {__version__}")
            raise typer.Exit(0)

    @app.callback()
    def _top(version: bool = typer.Option(False, "--version", help="print neudon's version and exit",
                                          is_eager=True, callback=_version)) -> None:
        pass

    found = sorted(m.name for m in pkgutil.iter_modules(commands.__path__))
    for name in [n for n in _ORDER if n in found] + [n for n in found if n not in _ORDER]:
        importlib.import_module(f"neudon_cli.commands.{name}").register(app, bench_app)
    return app


app = build_app()


def _one_line(text: str) -> str:
    """Control characters and undecodable bytes of a file name shown as escapes: the error stays one line."""
    text = "".join(ch if ch.isprintable() else ch.encode("unicode_escape", "backslashreplace").decode("ascii")
                   for ch in text)
    return escape(text)  # and no [...] in a message is taken for rich markup


def main() -> None:
    try:
        _main()
    except Exception as e:  # a bug, not bad input: still one line, with where it happened
        if os.environ.get("NEUDON_TRACEBACK"):
            raise
        tb = traceback.extract_tb(e.__traceback__)
        where = next((f for f in reversed(tb) if "neudon" in f.filename), tb[-1] if tb else None)
        at = f" at {Path(where.filename).name}:{where.lineno}" if where is not None else ""
        msg = _one_line(str(e))[:200]
        console.print(f"[bold red]error:[/] internal error ({type(e).__name__}: {msg}){at}; this is a bug in neudon, "
                      "please report it with the command (NEUDON_TRACEBACK=1 shows the traceback)",
                      highlight=False, soft_wrap=True, markup=True)
        sys.exit(INTERNAL_EXIT)


def _main() -> None:
    try:
        app(standalone_mode=False)
    except NeudonError as e:
        console.print(f"[bold red]error:[/] {_one_line(str(e))}", highlight=False, soft_wrap=True)
        sys.exit(e.exit_code)
    except MemoryError:
        console.print("[bold red]error:[/] out of memory; lower what this command holds at once (fit: --downscale, "
                      "--set train.rays=... / train.chunk=...; mesh: --res or --block)", highlight=False, soft_wrap=True)
        sys.exit(2)
    except RuntimeError as e:
        msg = str(e).lower()
        if type(e).__name__ != "OutOfMemoryError" and "out of memory" not in msg and "can't allocate memory" not in msg:
            raise
        where = "GPU memory" if "cuda" in msg or type(e).__name__ == "OutOfMemoryError" else "memory"
        console.print(f"[bold red]error:[/] out of {where}; lower what this command holds at once (fit: "
                      "--set train.rays=... / train.chunk=... or --downscale; mesh: --block or --res), or use "
                      "--device cpu", highlight=False, soft_wrap=True)
        sys.exit(2)
    except OSError as e:
        where = f"{e.filename}: " if getattr(e, "filename", None) else ""
        what = e.strerror or str(e) if where else str(e)
        console.print(f"[bold red]error:[/] {_one_line(where + str(what))}", highlight=False, soft_wrap=True)
        sys.exit(IO_EXIT)
    except KeyboardInterrupt:
        console.print("[yellow]interrupted[/]")
        sys.exit(130)
    except _click.UsageError as e:  # a bad option value or a missing argument: one line, as for bad input
        msg = e.format_message().replace("Value error, ", "")
        cmd = f" (see 'neudon {e.ctx.command_path.split(' ', 1)[1]} --help')" if e.ctx is not None and " " in e.ctx.command_path else ""
        console.print(f"[bold red]error:[/] {msg}{cmd}", highlight=False, soft_wrap=True)
        sys.exit(2)
    except _click.ClickException as e:
        e.show()
        sys.exit(2)
    except typer.Abort:
        sys.exit(130)
    except typer.Exit as e:
        sys.exit(e.exit_code)


if __name__ == "__main__":
    main()
