"""One memo for values built once per live object (a robot, a problem, a controller)."""

from __future__ import annotations


def per_object(cache: dict, owners: tuple, key, build):
    """``build()`` once per (the identities of ``owners``, ``key``) in ``cache``; the owners
    are kept alive with the value, so their ids stay unique while the entry exists."""
    k = (*map(id, owners), key)
    hit = cache.get(k)
    if hit is None:
        hit = cache[k] = (owners, build())
    return hit[1]
