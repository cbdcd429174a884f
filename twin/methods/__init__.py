"""Servo methods as a registry: ``get(name).build(...)`` gives a servo with ``step(images, ranges)``.

Built-ins: dhpvs, hpvs-c1, hpvs-c2 (the paper, bit-identical to PhotometricServo), dhpvs-robust
(M-estimator IRLS), dhpvs-depth (true range in L), dhpgm (photometric Gaussian mixtures),
dhpvs-authors (as the paper's public code computes it). Other
packages add methods through the entry-point group ``twin.methods`` (name = method name, value =
a Method object or a class whose no-argument instance is one), discovered on the first lookup of
a name that is not built in, or by :func:`names`. A plug-in that fails to load or to pass
:func:`~twin.methods.base.check_method` is not registered; looking its name up raises
:class:`PluginError`, one line naming the entry point, and :func:`plugin_errors` lists them.

The protocol is documented in twin.methods.base and docs/methods.md. No PyBullet here.
"""

from __future__ import annotations

import importlib.metadata

from twin.methods.base import Linearization, Method, NoOptions, Servo, check_method, make_options

ENTRY_POINT_GROUP = "twin.methods"


class UnknownMethodError(ValueError):
    """No method of that name; the message lists the known names."""


class PluginError(ValueError):
    """A ``twin.methods`` entry point failed to load or is not a valid method (one-line message)."""


_REGISTRY: dict[str, Method] = {}
_BUILTIN: tuple[str, ...] = ()
_PLUGIN_ERRORS: dict[str, str] = {}
_PLUGINS_LOADED = False


def register(method: Method, replace: bool = False) -> Method:
    """Add a method to the registry (checked with check_method); returns it.

    Raises:
        TypeError: not a method. ValueError: the name is taken (built-ins cannot be replaced).
    """
    check_method(method)
    name = method.name
    if name in _REGISTRY and (not replace or name in _BUILTIN):
        raise ValueError(f"method '{name}' is already registered")
    _REGISTRY[name] = method
    return method


def _load_plugins() -> None:
    global _PLUGINS_LOADED
    if _PLUGINS_LOADED:
        return
    _PLUGINS_LOADED = True
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        where = f"entry point '{ep.name} = {ep.value}' (group {ENTRY_POINT_GROUP})"
        try:
            obj = ep.load()
            if isinstance(obj, type):
                obj = obj()
            check_method(obj)
            if obj.name != ep.name:
                raise TypeError(f"it defines method '{obj.name}', not '{ep.name}'")
            register(obj)
        except Exception as exc:  # noqa: BLE001 - any failure of third-party code is reported, not raised here
            msg = " ".join(f"{type(exc).__name__}: {exc}".split())
            _PLUGIN_ERRORS[ep.name] = f"twin method plug-in {where} is broken: {msg}"


def reload_plugins() -> None:
    """Forget the plug-ins and discover the entry points again on the next lookup."""
    global _PLUGINS_LOADED
    for name in [n for n in _REGISTRY if n not in _BUILTIN]:
        del _REGISTRY[name]
    _PLUGIN_ERRORS.clear()
    _PLUGINS_LOADED = False


def get(name: str) -> Method:
    """The method registered as ``name``.

    Raises:
        PluginError: the plug-in of that name is broken. UnknownMethodError: no such method.
    """
    if name in _REGISTRY:
        return _REGISTRY[name]
    _load_plugins()
    if name in _REGISTRY:
        return _REGISTRY[name]
    if name in _PLUGIN_ERRORS:
        raise PluginError(_PLUGIN_ERRORS[name])
    raise UnknownMethodError(f"method: expected one of {', '.join(names())}, got {name!r}")


def names() -> tuple[str, ...]:
    """Every usable method: built-ins in their order, then plug-ins sorted by name."""
    _load_plugins()
    return _BUILTIN + tuple(sorted(n for n in _REGISTRY if n not in _BUILTIN))


def plugin_errors() -> dict[str, str]:
    """Entry-point name -> one-line error, for the plug-ins that could not be registered."""
    _load_plugins()
    return dict(_PLUGIN_ERRORS)


def _register_builtins() -> None:
    global _BUILTIN
    from twin.methods import authors, depth, paper, pgm, robust

    for m in (*paper.BUILTINS, *robust.BUILTINS, *depth.BUILTINS, *pgm.BUILTINS, *authors.BUILTINS):
        register(m)
    _BUILTIN = tuple(_REGISTRY)


_register_builtins()

__all__ = ["ENTRY_POINT_GROUP", "Linearization", "Method", "NoOptions", "PluginError", "Servo",
           "UnknownMethodError", "check_method", "get", "make_options", "names", "plugin_errors", "register",
           "reload_plugins"]
