"""Parts that register themselves: encoders, segmenters, policies and simulator backends.

A part is a class in its package, decorated with its registry's ``register`` (the way
``@generator`` registers an asset and ManiSkill's ``register_env`` an environment). The entry
carries what the rest of pocr-bench needs to know about the part (an encoder's output width and
checkpoint, a policy's input keys), so the CLI's choices, ``Method.weights()`` and the weights
manager read the registry instead of keeping lists of their own.

The modules of a package (or the one module a registry names) are imported on the first
lookup, not when the package is, so that ``pocr-bench --help`` stays fast. Where importing is
itself costly (the simulators), the module names say which parts exist:
``sim/<name>_backend.py`` holds backend ``<name>``.
"""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass, field
from typing import Any

from .errors import UsageError


@dataclass(frozen=True)
class Entry:
    name: str
    target: Any  # the registered class
    info: dict = field(default_factory=dict)

    def __getattr__(self, key: str):
        if key == "info":  # not yet set (a copy being built): no lookup through itself
            raise AttributeError(key)
        try:
            return self.info[key]
        except KeyError:
            raise AttributeError(key) from None


class Registry:
    def __init__(self, kind: str, package: str, module_suffix: str | None = None):
        self.kind, self.package, self.module_suffix = kind, package, module_suffix
        self._entries: dict[str, Entry] = {}
        self._imported = False

    def register(self, name: str, **info):
        def decorate(target):
            if name in self._entries and self._entries[name].target is not target:
                raise ValueError(f"{self.kind} {name!r} is registered twice")
            self._entries[name] = Entry(name, target, info)
            return target

        return decorate

    def _modules(self) -> list[str]:
        """The package's modules (none when ``package`` is a single module)."""
        path = getattr(importlib.import_module(self.package), "__path__", None)
        return (
            sorted(m.name for m in pkgutil.iter_modules(path) if not m.name.startswith("_")) if path else []
        )

    def _import_all(self) -> None:
        if not self._imported:
            importlib.import_module(self.package)
            for module in self._modules():
                if self.module_suffix is None or module.endswith(self.module_suffix):
                    importlib.import_module(f"{self.package}.{module}")
            self._imported = True

    def names(self) -> tuple[str, ...]:
        if self.module_suffix is not None:
            return tuple(
                m.removesuffix(self.module_suffix) for m in self._modules() if m.endswith(self.module_suffix)
            )
        self._import_all()
        return tuple(sorted(self._entries))

    def __contains__(self, name: str) -> bool:
        return name in self.names()

    def get(self, name: str) -> Entry:
        if name not in self._entries:
            if self.module_suffix is not None and name in self.names():
                importlib.import_module(f"{self.package}.{name}{self.module_suffix}")
            else:
                self._import_all()
        if name not in self._entries:
            raise UsageError(f"unknown {self.kind} {name!r}: choose one of {', '.join(self.names())}")
        return self._entries[name]

    def entries(self) -> list[Entry]:
        return [self.get(name) for name in self.names()]


ENCODERS = Registry("encoder", "pocr_bench.what")
SEGMENTERS = Registry("segmenter", "pocr_bench.where")
POLICIES = Registry("policy", "pocr_bench.learn.policies")
BACKENDS = Registry("backend", "pocr_bench.sim", module_suffix="_backend")
