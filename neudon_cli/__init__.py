"""The `neudon` command line: a thin Typer shell over `neudon_core`."""
