"""What the commands share: the set-up and --json options, output, and one-line errors."""
from __future__ import annotations

import functools
import json
import sys
from typing import Any, Callable

import click
import numpy as np


def _load_setup(path: str | None, shape: tuple[int, int] | None = None):
    from holopose.optics.setup import SetUp
    setup = SetUp.from_toml(path) if path else SetUp.default()
    if shape is not None and tuple(shape) != setup.shape:
        setup = setup.replace(shape=tuple(int(s) for s in shape))
    return setup


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.generic,)):
        return value.item()
    try:
        return float(value)
    except (TypeError, ValueError):
        return str(value)


def _emit(as_json: bool, record: dict[str, Any], text: str) -> None:
    if as_json:
        click.echo(json.dumps(record, indent=None, default=_json_default))
    else:
        click.echo(text)


def _friendly(fn: Callable) -> Callable:
    """Turn library errors into one clear line and exit code 1 (JSON with --json)."""
    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except (ValueError, TypeError, FileNotFoundError, FileExistsError, OSError) as exc:
            if kwargs.get("as_json"):
                click.echo(json.dumps({"error": str(exc), "type": type(exc).__name__}))
                sys.exit(1)
            raise click.ClickException(str(exc)) from exc
    return wrapper


_json_opt = click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
_setup_opt = click.option("--setup", "setup_path", type=click.Path(dir_okay=False),
                          default=None, help="Set-up TOML (default: the reference set-up).")


def _parse_range(text: str) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in text.split(":"))
    except ValueError:
        raise ValueError(f"--z-um takes A:B (um), got {text!r}") from None
    if a > b:
        raise ValueError(f"--z-um A:B needs A <= B, got {text!r}")
    return a, b
