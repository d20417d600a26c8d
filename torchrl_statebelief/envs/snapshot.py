"""Plain-data snapshots of Python objects, so that Python envs resume mid-episode from a checkpoint.

A gymnasium-style env keeps its episode in attributes: numpy arrays, numbers, lists, numpy
generators, nested helper objects (POPGym's card ``Deck``, MinAtar's game). :func:`snapshot`
turns those attributes into what a ``torch.load(weights_only=True)`` accepts (tensors, numbers,
strings, lists, dicts), and :func:`restore` writes them back into an object of the same class,
in place: generators get their state back (so objects sharing a generator still share it) and
arrays keep their identity where the shape allows. No pickle is involved, so a checkpoint
never runs code when it is loaded.

Example:
    >>> import numpy as np
    >>> class Walk:
    ...     def __init__(self):
    ...         self.rng, self.position = np.random.default_rng(0), np.zeros(2)
    ...     def step(self):
    ...         self.position += self.rng.normal(size=2)
    ...         return self.position.copy()
    >>> walk = Walk(); _ = walk.step(); saved = snapshot(walk)
    >>> other = Walk(); restore(other, saved)
    >>> bool(np.array_equal(walk.step(), other.step()))
    True
"""

from __future__ import annotations

import random
from collections.abc import Iterable
from typing import Any

import numpy as np
import torch

__all__ = ["restore", "snapshot"]

_KIND = "__snapshot__"  # marks an encoded value (a dict with this key is never a plain dict)
_SCALARS = (type(None), bool, int, float, str)


def snapshot(obj: Any, *, attributes: Iterable[str] | None = None) -> dict[str, Any]:
    """The attributes of ``obj`` (recursively) as plain data: all of them, or those named.

    Raises:
        TypeError: an attribute holds something with no plain-data form (a function, a file, a
            C object); the message names its path.
    """
    return _attributes(obj, attributes, prefix="")


def _attributes(obj: Any, attributes: Iterable[str] | None, *, prefix: str) -> dict[str, Any]:
    names = vars(obj) if attributes is None else attributes
    return {name: _encode(getattr(obj, name), prefix + name) for name in names}


def restore(obj: Any, state: dict[str, Any]) -> None:
    """Writes :func:`snapshot`'s ``state`` back into ``obj`` (an object of the snapshot's class)."""
    for name, value in state.items():
        setattr(obj, name, _restored(getattr(obj, name, None), value, name))


def _encode(value: Any, path: str) -> Any:
    if isinstance(value, _SCALARS):
        return value
    if isinstance(value, np.generic):
        return {_KIND: "numpy_scalar", "dtype": value.dtype.str, "value": value.item()}
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "biuf":
            return {_KIND: "array", "data": torch.from_numpy(value.copy())}
        if value.dtype.kind in "US":
            return {_KIND: "text_array", "dtype": value.dtype.str, "data": value.tolist()}
        raise TypeError(f"snapshot: {path!r} is an array of dtype {value.dtype}; no plain-data form.")
    if isinstance(value, np.dtype):
        return {_KIND: "dtype", "dtype": value.str}
    if isinstance(value, np.random.Generator):
        return {_KIND: "generator", "state": value.bit_generator.state}
    if isinstance(value, np.random.RandomState):
        return {_KIND: "random_state", "state": _encode(value.get_state(legacy=False), path)}
    if isinstance(value, random.Random):
        return {_KIND: "python_random", "state": _encode(value.getstate(), path)}
    if isinstance(value, torch.Tensor):
        return value.clone()
    if isinstance(value, list):
        return [_encode(item, f"{path}[{i}]") for i, item in enumerate(value)]
    if isinstance(value, tuple):
        return {_KIND: "tuple", "items": [_encode(item, f"{path}[{i}]") for i, item in enumerate(value)]}
    if isinstance(value, dict):
        if not all(isinstance(key, (str, int)) for key in value):
            raise TypeError(f"snapshot: {path!r} is a dict with keys other than str and int.")
        return {
            _KIND: "dict",
            "keys": list(value),
            "values": [_encode(item, f"{path}[{key!r}]") for key, item in value.items()],
        }
    if hasattr(value, "__dict__") and not isinstance(value, type) and not callable(value):
        return {
            _KIND: "object",
            "class": type(value).__qualname__,
            "attributes": _attributes(value, None, prefix=f"{path}."),
        }
    raise TypeError(
        f"snapshot: {path!r} holds a {type(value).__name__}, which has no plain-data form; leave it "
        "out (name the attributes to save) or keep the episode's state in arrays, numbers, lists and "
        "numpy generators."
    )


def _restored(current: Any, value: Any, path: str) -> Any:
    """``value`` decoded, written into ``current`` where it can be (generators, arrays, objects, lists)."""
    if isinstance(value, torch.Tensor):
        return value.clone()
    if isinstance(value, list):
        same = isinstance(current, list) and len(current) == len(value)
        items = [
            _restored(current[i] if same else None, item, f"{path}[{i}]") for i, item in enumerate(value)
        ]
        if isinstance(current, list):
            current[:] = items  # in place: other holders of the list see it too
            return current
        return items
    kind = value.get(_KIND) if isinstance(value, dict) else None
    if kind is None:
        return value
    if kind == "numpy_scalar":
        return np.dtype(value["dtype"]).type(value["value"])
    if kind == "dtype":
        return np.dtype(value["dtype"])
    if kind == "array":
        data = value["data"].numpy()
        fits = isinstance(current, np.ndarray) and current.flags.writeable
        if fits and current.shape == data.shape and current.dtype == data.dtype:
            current[...] = data  # in place: other holders of the array see it too
            return current
        return data.copy()
    if kind == "text_array":
        return np.array(value["data"], dtype=value["dtype"])
    if kind in ("tuple", "dict"):
        items = value["items"] if kind == "tuple" else value["values"]
        names = range(len(items)) if kind == "tuple" else value["keys"]
        old = dict(enumerate(current)) if kind == "tuple" and isinstance(current, tuple) else current
        old = old if isinstance(old, dict) else {}
        decoded = [
            _restored(old.get(name), item, f"{path}[{name!r}]")
            for name, item in zip(names, items, strict=True)
        ]
        return tuple(decoded) if kind == "tuple" else dict(zip(names, decoded, strict=True))
    return _restored_stateful(current, value, kind, path)


def _restored_stateful(current: Any, value: dict[str, Any], kind: str, path: str) -> Any:
    if kind == "generator":
        if not isinstance(current, np.random.Generator):
            current = np.random.Generator(getattr(np.random, value["state"]["bit_generator"])())
        current.bit_generator.state = value["state"]
        return current
    if kind == "random_state":
        current = current if isinstance(current, np.random.RandomState) else np.random.RandomState()
        current.set_state(_restored(None, value["state"], path))
        return current
    if kind == "python_random":
        current = current if isinstance(current, random.Random) else random.Random()
        current.setstate(_restored(None, value["state"], path))
        return current
    if kind == "object":
        if type(current).__qualname__ != value["class"]:
            raise ValueError(
                f"restore: {path!r} was a {value['class']} when saved and is a {type(current).__name__} "
                "here; restore into an object built like the one the snapshot was taken from."
            )
        for name, item in value["attributes"].items():
            setattr(current, name, _restored(getattr(current, name, None), item, f"{path}.{name}"))
        return current
    raise ValueError(f"restore: {path!r} has an unknown encoding {kind!r}; was it written by snapshot()?")
