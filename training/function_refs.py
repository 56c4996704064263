"""Functions stored by name: ``"module:qualname"``, plus their parameters.

A run's config holds its observation and reward terms, and a term holds its function. A
checkpoint stores the config as data, so it stores each function by the name it is imported
by, and loading imports it again (``torch.load(..., weights_only=True)`` then reads only
tensors and plain data). A term function with parameters (e.g. the height scan's grid) is an
object whose class has ``params()`` (plain data) and ``from_params(params)``; it is stored as
``{"function": "module:Class", "params": {...}}``. A function without an importable name, a
lambda or a function defined inside another, is refused when the config is turned into data,
at the start of a run, instead of failing at its first checkpoint.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from torchref.exceptions import CheckpointError, ConfigError

SEPARATOR = ":"
"""Between the module and the qualified name."""


def function_ref(func: Callable) -> str:
    """The importable name of ``func``.

    Raises:
        ConfigError: A lambda or a local function, or a name that does not import back to
            ``func`` (e.g. a function replaced after its definition).
    """
    module = getattr(func, "__module__", None)
    qualname = getattr(func, "__qualname__", None)
    if not module or not qualname or "<" in qualname:
        raise ConfigError(
            f"{func!r} has no importable name, so a checkpoint cannot store it: define the "
            "term's function at module level (a lambda or a function inside another has none)"
        )
    ref = f"{module}{SEPARATOR}{qualname}"
    try:
        found = resolve_function(ref)
    except CheckpointError as err:
        raise ConfigError(f"{func!r} is not importable as {ref!r}: {err}") from err
    if found is not func:
        raise ConfigError(f"{ref!r} imports another object than {func!r}")
    return ref


def resolve_function(ref: str) -> Callable:
    """The function an importable name refers to.

    Raises:
        CheckpointError: The module or the name does not exist, or is not callable.
    """
    module, sep, qualname = ref.partition(SEPARATOR)
    if not sep or not module or not qualname:
        raise CheckpointError(f"a stored function is named 'module:qualname', got {ref!r}")
    try:
        obj = importlib.import_module(module)
        for part in qualname.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as err:
        raise CheckpointError(
            f"cannot import the stored function {ref!r}: {err} (a term defined in a script or "
            "notebook is importable only from there: put it in a module)"
        ) from err
    if not callable(obj):
        raise CheckpointError(f"the stored name {ref!r} is not a function")
    return obj


def function_data(func: Callable) -> str | dict:
    """``func`` as plain data: its name (:func:`function_ref`), or for a parametrised term
    function its class's name and ``params()``.

    Raises:
        ConfigError: See :func:`function_ref`; or an object whose class lacks ``from_params``.
    """
    if isinstance(func, type) or not hasattr(func, "params"):
        return function_ref(func)
    cls = type(func)
    if not callable(getattr(cls, "from_params", None)):
        raise ConfigError(f"{cls.__name__} has params() but no from_params(): it cannot be stored")
    return {"function": function_ref(cls), "params": func.params()}


def function_from_data(data: str | dict) -> Callable:
    """The function of :func:`function_data`'s output.

    Raises:
        CheckpointError: A name that does not import, or a malformed entry.
    """
    if isinstance(data, str):
        return resolve_function(data)
    if not isinstance(data, dict) or set(data) != {"function", "params"}:
        raise CheckpointError(f"a stored function is a name or {{function, params}}, got {data!r}")
    return resolve_function(data["function"]).from_params(data["params"])
