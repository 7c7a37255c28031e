"""Explicit name registries behind the create_* factories.

An entry is either a callable or a lazy "package.module:attribute" string, imported on first use so that
registering costs nothing and an import error inside the registered module surfaces unchanged (nothing is
scanned, nothing is swallowed). Entries may carry default keyword arguments, so one factory function can serve
several names (every gym_* task uses one MuJoCo factory).
"""
from __future__ import annotations

import difflib
import functools
import importlib
import inspect
import os
import re
import sys
from typing import Any, Callable

_LAZY_ENTRY = re.compile(r"[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*:[A-Za-z_][\w]*")


class UnknownNameError(ValueError):
    """A name that is not in a registry; the message lists the known names."""


class RegisteredModuleNotFoundError(ModuleNotFoundError, ValueError):
    """A lazy entry's module does not exist (a typo in 'module:attribute'): also a ValueError, so that the scripts
    say it in one line, as they do the config checks' errors."""


class RegisteredAttributeError(AttributeError, ValueError):
    """A lazy entry's module has no such attribute (a typo): one line from the scripts, as above."""


class ModuleImportError(ImportError):
    """A registered or plugin module raised while it was imported: its own error is the cause. An ImportError, so
    that the scripts show its traceback (they shrink ValueErrors, the config checks' errors, to one line)."""


def registering_modules() -> tuple[str, ...]:
    """The modules whose code is running a register() call, innermost first: each module-level frame out from here
    (a plugin's `nets.py` being imported by its package's `__init__`, being imported by the script, `__main__`).
    Function frames are passed over: the wrappers (create_apprfunc.register) and a plugin's helper that does the
    calls count as the module that ran them. () where no module's code is running (a thread's function)."""
    names, frame = [], sys._getframe(1)
    while frame is not None:
        if frame.f_code.co_name == "<module>":
            names.append(str(frame.f_globals.get("__name__", "?")))
        frame = frame.f_back
    return tuple(names)


def _entry_id(entry: Any) -> str:
    """What an entry (or a callable default) stands for: the lazy string, or module:qualname of a callable (a
    reloaded module's class is a new object with the same id; a partial by its function and arguments)."""
    if isinstance(entry, str):
        return entry
    if isinstance(entry, functools.partial):
        return f"partial({_entry_id(entry.func)}, {entry.args!r}, {entry.keywords!r})"
    return f"{getattr(entry, '__module__', '?')}:{getattr(entry, '__qualname__', repr(entry))}"


def _same(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Equal default kwargs, callables compared by what they stand for (a reload makes new objects); False where
    comparing them fails (a numpy array's ambiguous truth value)."""
    def key(d: dict[str, Any]) -> dict[str, Any]:
        return {k: ("callable", _entry_id(v)) if callable(v) else v for k, v in d.items()}

    try:
        return bool(key(a) == key(b))
    except Exception:  # noqa: BLE001 - an incomparable value is not the same
        return False


def _module_file(name: str) -> str | None:
    path = getattr(sys.modules.get(name), "__file__", None)
    return os.path.realpath(path) if path else None


class Registry:
    def __init__(self, kind: str, key_name: str, takes_run_kwargs: bool = False) -> None:
        self.kind = kind  # "algorithm", "env", ... used in messages
        self.key_name = key_name  # the kwargs key that selects an entry, for messages
        # entries called with the run's whole kwargs (algorithms, buffers, samplers, evaluators, trainers): a
        # registered default of a config key is refused, since the run's value (or its training default, which
        # init_args fills in) always wins, or it would apply unrecorded in config.json
        self.takes_run_kwargs = takes_run_kwargs
        self._entries: dict[str, tuple[Callable | str, dict[str, Any]]] = {}
        # name -> the modules whose code registered it, innermost first (registering_modules), and the entry's id
        # when registered (get() swaps a lazy string for the object it names, which may live elsewhere)
        self._origins: dict[str, tuple[str, ...]] = {}
        self._ids: dict[str, str] = {}

    def register(self, name: str, entry: Callable | str, overwrite: bool = False, **default_kwargs: Any) -> None:
        """Add `name`, noting the module that registers it (`origin`). The same module registering the same entry
        (module:qualname) and defaults again (a reload, a notebook cell run again) takes the new object; anything
        else already registered needs overwrite=True."""
        if not isinstance(name, str) or not name:
            raise ValueError(f"{self.kind} name must be a non-empty string, got {name!r}")
        if isinstance(entry, str) and not _LAZY_ENTRY.fullmatch(entry):
            raise ValueError(f"lazy {self.kind} entry must read 'package.module:attribute', got {entry!r}")
        if not (isinstance(entry, str) or callable(entry)):
            raise TypeError(f"{self.kind} entry for {name!r} must be callable or 'module:attribute', got {entry!r}")
        chain = registering_modules()
        origin = chain[0] if chain else None
        if name in self._entries and not overwrite:
            _, old_defaults = self._entries[name]
            old_origin = self.origin(name)
            if (old_origin is not None and old_origin == origin and self._ids.get(name) == _entry_id(entry)
                    and _same(old_defaults, default_kwargs)):
                self._entries[name] = (entry, dict(default_kwargs))  # the reloaded code, not the old object
                return
            hint = "pass overwrite=True to replace it"
            main_file = _module_file("__main__")
            if old_origin == "__main__" and origin != "__main__" and main_file and _module_file(origin) == main_file:
                hint = (f"this file runs as the script and was imported again as module {origin!r} (named in "
                        "`plugins`?): put the register() calls in a module of their own and name that one")
            by = f" (by module {old_origin!r})" if old_origin else ""
            raise ValueError(f"{self.kind} {name!r} is already registered{by}; {hint}")
        if self.takes_run_kwargs:
            from gops_dsacd.utils.config import KEYS

            taken = sorted(k for k in default_kwargs if k in KEYS)
            if taken:
                raise ValueError(f"{self.kind} {name!r}: default kwargs {taken} are config keys, which the run's "
                                 "kwargs (or their training defaults) set, unseen by config.json otherwise; allowed: "
                                 "set them in the run's kwargs (the example script's dict) instead")
        self._entries[name] = (entry, dict(default_kwargs))
        self._ids[name] = _entry_id(entry)
        if chain:
            self._origins[name] = chain
        else:
            self._origins.pop(name, None)

    def origin(self, name: str) -> str | None:
        """The module whose code registered `name` (None: unknown, an entry restored from a snapshot, or one
        registered outside any module's code)."""
        chain = self._origins.get(name)
        return chain[0] if chain else None

    def origin_chain(self, name: str) -> tuple[str, ...]:
        """The modules whose import ran the registration, innermost first (a plugin package's `nets` submodule,
        the package that imported it, ..., the script): importing any of them but the script registers it again."""
        return self._origins.get(name, ())

    def registered_by(self, name: str) -> str:
        """"registered by module 'm'" for messages, or "registered" where the module is unknown."""
        origin = self.origin(name)
        return f"registered by module {origin!r}" if origin else "registered"

    def snapshot(self) -> dict[str, tuple[Callable | str, dict[str, Any]]]:
        """The entries, to rebuild this registry in another process (the Ray trainers' actors), where names
        registered at run time in the driver would otherwise be unknown."""
        return dict(self._entries)

    def restore(self, entries: dict[str, tuple[Callable | str, dict[str, Any]]]) -> None:
        """Add the entries of a snapshot, replacing same-named ones (a replaced entry's origin is then unknown)."""
        for name, (entry, defaults) in entries.items():
            if name in self._entries:
                old, old_defaults = self._entries[name]
                if _entry_id(old) == _entry_id(entry) and _same(old_defaults, defaults):
                    self._entries[name] = (entry, defaults)
                    continue
            self._origins.pop(name, None)
            self._entries[name] = (entry, defaults)
            self._ids[name] = _entry_id(entry)

    def names(self) -> list[str]:
        return sorted(self._entries)

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def check(self, name: Any, key_name: str | None = None) -> None:
        """Raise UnknownNameError naming the key, the value and the known names."""
        if name not in self._entries:
            close = self._closest(str(name))
            hint = f" (did you mean {close!r}?)" if close else ""
            raise UnknownNameError(
                f"unknown {self.kind} {key_name or self.key_name}={name!r}{hint}; known: {', '.join(self.names())}. "
                f"Other packages add entries with {self.kind_module()}.register(...); a run names the module that "
                "registers them in its `plugins` key, so that config.json, --resume and example_run import it (for a "
                "run whose config.json does not name it: --plugins my_pkg.register)"
            )

    def _closest(self, name: str) -> str | None:
        """The known name meant: the same but for case ("dsact"), the env whose Gymnasium task it is (env_id
        gym_hopper for "Hopper-v5"), else the closest spelling, case ignored."""
        lower = {n.lower(): n for n in self.names()}
        if name.lower() in lower:
            return lower[name.lower()]
        for entry, (_, defaults) in sorted(self._entries.items()):  # an env's Gymnasium task id
            if isinstance(defaults.get("gym_id"), str) and defaults["gym_id"].lower() == name.lower():
                return entry
        close = difflib.get_close_matches(name.lower(), list(lower), n=1)
        return lower[close[0]] if close else None

    def kind_module(self) -> str:
        return f"gops_dsacd.create_pkg.create_{self.kind}"

    def get(self, name: str, key_name: str | None = None) -> tuple[Callable, dict[str, Any]]:
        """The callable (imported if lazy) and its registered default kwargs; an unknown name is an error naming
        `key_name` (default: the registry's own key)."""
        self.check(name, key_name)
        entry, defaults = self._entries[name]
        if isinstance(entry, str):
            module_name, attr = entry.split(":", 1)
            try:
                module = importlib.import_module(module_name)  # import errors inside the module surface as they are
            except ModuleNotFoundError as exc:
                if exc.name is None or not (exc.name == module_name or module_name.startswith(exc.name + ".")):
                    raise  # a module the registered one imports is missing: its own error says which
                raise RegisteredModuleNotFoundError(f"{self.kind} {name!r} is registered as {entry!r}, but there is "
                                                    f"no module {exc.name!r}", name=exc.name) from exc
            except Exception as exc:  # noqa: BLE001 - a bug in the module: as an ImportError it keeps its traceback
                raise ModuleImportError(f"{self.kind} {name!r}: its module {module_name!r} failed to import "
                                        f"({type(exc).__name__}: {exc})") from exc
            try:
                entry = getattr(module, attr)
            except AttributeError as exc:
                import difflib

                close = difflib.get_close_matches(attr, [a for a in dir(module) if not a.startswith("_")], n=1)
                raise RegisteredAttributeError(f"{self.kind} {name!r} is registered as {module_name}:{attr}, but "
                                               f"{module_name} has no attribute {attr!r}"
                                               + (f" (did you mean {close[0]!r}?)" if close else "")) from exc
            if not callable(entry):
                raise TypeError(f"{self.kind} {name!r} is registered as {module_name}:{attr}, which is not callable "
                                f"({type(entry).__name__})")
            self._entries[name] = (entry, defaults)
        return entry, dict(defaults)

    def create(self, name: str, *args: Any, **kwargs: Any) -> Any:
        """Call the entry for `name` with its registered defaults overridden by kwargs."""
        factory, defaults = self.get(name)
        if self.takes_run_kwargs and not _takes_var_keyword(factory):  # it failed inside, on the first run key
            raise TypeError(f"{self.kind} {name!r} ({_entry_id(factory)}) is called with the run's whole kwargs; "
                            f"allowed: a callable that takes **kwargs, which its signature {_signature(factory)} "
                            "does not")
        return factory(*args, **{**defaults, **kwargs})


def _signature(fn: Callable) -> str:
    try:
        return str(inspect.signature(fn))
    except (TypeError, ValueError):  # a builtin without one
        return "(?)"


def _takes_var_keyword(fn: Callable) -> bool:
    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return True  # nothing to check against: let the call say
    return any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params)
