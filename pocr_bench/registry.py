"""Parts that register themselves: encoders, segmenters, policies and simulator backends.

A part is a class in its package, decorated with its registry's ``register`` (the way
``@generator`` registers an asset and ManiSkill's ``register_env`` an environment). The entry
carries what the rest of pocr-bench needs to know about the part (an encoder's output width and
checkpoint, a policy's input keys), so the CLI's choices, ``Method.weights()`` and the weights
manager read the registry instead of keeping lists of their own.

The modules of a package (or the one module a registry names) are imported on the first
lookup, not when the package is, so that ``pocr-bench --help`` stays fast. Installed packages add
parts the same way, through the ``pocr_bench.plugins`` entry-point group (see :func:`plugins`). Where importing is
itself costly (the simulators), the module names say which parts exist:
``sim/<name>_backend.py`` holds backend ``<name>``.
"""

from __future__ import annotations

import importlib
import pkgutil
import sys
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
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
                if _loading is not None:
                    raise UsageError(f"its {self.kind} {name!r} clashes with one already registered")
                raise ValueError(f"{self.kind} {name!r} is registered twice")
            provenance = {"plugin": _loading.label} if _loading is not None else {}
            self._entries[name] = Entry(name, target, info | provenance)
            return target

        return decorate

    def _modules(self) -> list[str]:
        """The package's modules (none when ``package`` is a single module)."""
        path = getattr(importlib.import_module(self.package), "__path__", None)
        return (
            sorted(m.name for m in pkgutil.iter_modules(path) if not m.name.startswith("_")) if path else []
        )

    def _import_built_in(self) -> None:
        if not self._imported:
            importlib.import_module(self.package)
            for module in self._modules():
                if self.module_suffix is None or module.endswith(self.module_suffix):
                    importlib.import_module(f"{self.package}.{module}")
            self._imported = True

    def _import_all(self) -> None:
        self._import_built_in()
        plugins()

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


PLUGIN_GROUP = "pocr_bench.plugins"
PLUGGABLE = (ENCODERS, SEGMENTERS, POLICIES)


@dataclass
class Plugin:
    """An installed package's parts. Its entry point in the ``pocr_bench.plugins`` group names a
    module; importing it registers its encoders, segmenters and policies with the decorators the
    built-in parts use, and the module may name ``METHODS`` (a list of ``Method``) and ``TASKS``
    (a folder of task files)."""

    name: str  # the entry point's name
    distribution: str
    version: str
    methods: list = field(default_factory=list)
    tasks: Path | None = None

    @property
    def label(self) -> str:
        """What a run's hash and row record of it: an edit released as a new version redoes its runs."""
        return f"{self.distribution} {self.version}"


_plugins: list[Plugin] | None = None
_loading: Plugin | None = None  # the plugin whose module is being imported


def plugins() -> list[Plugin]:
    """The installed plugins that loaded, found once per process. One that fails (an import
    error, a name that is built in) is named in one warning with its error, and is left out
    whole: the rest, built-in or not, still work."""
    global _plugins
    if _plugins is None:
        _plugins = []  # first: a plugin that looks parts up as it loads sees those loaded so far
        points = sorted(entry_points(group=PLUGIN_GROUP), key=lambda p: p.name)
        for registry in PLUGGABLE if points else ():  # a clash is told from the built-in parts
            registry._import_built_in()
        for point in points:
            plugin = _load(point)
            if plugin is not None:
                _plugins.append(plugin)
    return _plugins


def _load(point) -> Plugin | None:
    global _loading
    distribution = point.dist.name if point.dist else "?"
    version = point.dist.version if point.dist else "?"
    plugin = Plugin(point.name, distribution, version)
    before = {registry: dict(registry._entries) for registry in PLUGGABLE}
    _loading = plugin
    try:
        module = point.load()
        plugin.methods = list(getattr(module, "METHODS", []))
        tasks = getattr(module, "TASKS", None)
        plugin.tasks = Path(tasks) if tasks is not None else None
        if plugin.tasks is not None and not plugin.tasks.is_dir():
            raise UsageError(f"its TASKS {plugin.tasks} is not a folder")
    except (Exception, SystemExit) as error:  # a plugin's own code: whatever it raises, even
        # sys.exit(), the rest must still work
        for registry, entries in before.items():
            registry._entries = entries
        print(
            f"pocr-bench: warning: plugin {point.name} ({plugin.label}) left out: "
            f"{type(error).__name__}: {error}",
            file=sys.stderr,
        )
        return None
    finally:
        _loading = None
    return plugin


def plugin_label(registry: Registry, name: str) -> str | None:
    """The plugin that registered the part ``name``, or None for a built-in part."""
    return registry.get(name).info.get("plugin")
