"""Whether a cached bench entry was made with the settings asked for now.

Why not plain equality: every new config key (a new loss, off by default) would invalidate hours of cached
fits that ran, in effect, with that key at its neutral default. A key the cached entry lacks matches when
the current value is the dataclass default (what the older code did); every key both have must be equal.
"""

from __future__ import annotations

from typing import Any


def same_train_config(old: dict[str, Any], new: dict[str, Any]) -> bool:
    from ..method.config import LEGACY_DEFAULTS, Config, _flatten

    o, n = _flatten(old), _flatten(new)
    base = {**_flatten(Config().to_dict()), **LEGACY_DEFAULTS}
    for k, v in n.items():
        if k in o:
            if o[k] != v:
                return False
        elif k not in base or base[k] != v:
            return False
    return True


def same_signature(old: dict[str, Any] | None, new: dict[str, Any], config_key: str) -> bool:
    """Signatures equal except `config_key` (a train config dict), compared with `same_train_config`."""
    if not isinstance(old, dict):
        return False
    rest = lambda d: {k: v for k, v in d.items() if k != config_key}  # noqa: E731
    return rest(old) == rest(new) and same_train_config(old.get(config_key, {}), new.get(config_key, {}))
