"""TorchRL components for partial observability where the true state is a resource.

Subpackages are imported on first use, so ``import torchrl_statebelief`` is cheap and
pulls in no optional package: ``torchrl_statebelief.experiment`` loads the experiment
toolkit (and TorchRL) only when it is touched.

Examples:
    >>> import torchrl_statebelief as tsb
    >>> tsb.keys.STATE
    'state'
"""

from __future__ import annotations

import importlib
import pkgutil
from types import ModuleType

__version__ = "0.1.0"

_SUBMODULES = frozenset(info.name for info in pkgutil.iter_modules(__path__))


def __getattr__(name: str) -> ModuleType:
    if name in _SUBMODULES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_SUBMODULES])
