"""Test helper: copies of nested task dicts with one item changed or removed (the bad-input tests)."""

from __future__ import annotations

import copy
from typing import Any

DELETE = object()  # marker: remove the item


def with_item(d: dict, path: tuple, value: Any) -> dict:
    """A deep copy of ``d`` with the item at ``path`` set to ``value`` (or deleted when value is DELETE)."""
    out = copy.deepcopy(d)
    node = out
    for key in path[:-1]:
        node = node[key]
    if value is DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return out
