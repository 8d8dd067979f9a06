"""Reading a JSON file a user can edit (scene.json, transforms.json, run.json, config.json, crop volumes).

Every failure is an `InputError` naming the file: missing or unreadable, undecodable bytes, invalid JSON,
nesting deep enough to exhaust Python's recursion (json raises RecursionError there, not a ValueError), or
a top-level value of the wrong type.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .errors import InputError


def read_json(path: str | Path, what: str, expect: type | None = dict) -> Any:
    """The parsed file; `what` names it in the messages ("run info", "crop volume")."""
    path = Path(path)
    try:
        text = path.read_text()
    except UnicodeDecodeError as e:
        raise InputError(f"{path}: not valid JSON ({e})") from None
    except OSError as e:
        raise InputError(f"{path}: cannot read the {what} ({e.strerror or type(e).__name__})") from None
    try:
        d = json.loads(text)
    except ValueError as e:
        raise InputError(f"{path}: not valid JSON ({e})") from None
    except RecursionError:
        raise InputError(f"{path}: not valid JSON (nested too deeply)") from None
    if expect is not None and not isinstance(d, expect):
        raise InputError(f"{path}: not a {what} (a JSON {expect.__name__} was expected)")
    return d
