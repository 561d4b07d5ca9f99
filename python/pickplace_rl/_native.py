"""The Rust extension, as the package uses it: every function, method, constructor and getter
of ``_pickplace`` turns a Rust panic (pyo3's ``PanicException``, a ``BaseException`` that
``except Exception`` does not catch) into a ``RuntimeError`` naming it as an internal error.
Bad input is refused before any panic can happen, with ``ValueError`` or ``TypeError``; a panic
is a bug of the package, to be reported."""

from __future__ import annotations

import functools
import inspect
from typing import Any, Callable

from . import _pickplace
from ._pickplace import PanicException


def _internal_error(err: BaseException) -> RuntimeError:
    return RuntimeError(f"pickplace_rl internal error (a panic in its Rust core; please report it): {err}")


def guard(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``fn`` with a Rust panic raised as ``RuntimeError`` (from the panic)."""

    @functools.wraps(fn)
    def call(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except PanicException as err:
            raise _internal_error(err) from err

    return call


def _guarded_class(base: type) -> type:
    """A subclass of the extension class ``base`` whose constructor, methods and getters are
    guarded (pyo3 classes cannot be wrapped in place; they are declared ``subclass`` for this)."""
    namespace: dict[str, Any] = {"__doc__": base.__doc__, "__module__": __name__, "__qualname__": base.__name__}
    for name, attr in vars(base).items():
        static = inspect.getattr_static(base, name)
        if name == "__new__":
            new = guard(base.__new__)
            namespace["__new__"] = staticmethod(new)
        elif name.startswith("__"):
            continue
        elif isinstance(static, (staticmethod, classmethod)):
            namespace[name] = type(static)(guard(static.__func__))
        elif inspect.isgetsetdescriptor(static) or isinstance(static, property):
            namespace[name] = property(guard(static.__get__), doc=static.__doc__)
        elif callable(attr):
            namespace[name] = guard(attr)
    return type(base.__name__, (base,), namespace)


EnvCore = _guarded_class(_pickplace.EnvCore)
VecCore = _guarded_class(_pickplace.VecCore)
AgentCore = _guarded_class(_pickplace.AgentCore)

compute_rewards = guard(_pickplace.compute_rewards)
plan = guard(_pickplace.plan)
evaluate = guard(_pickplace.evaluate)
train = guard(_pickplace.train)
resolve_config = guard(_pickplace.resolve_config)
config_toml = guard(_pickplace.config_toml)
presets = guard(_pickplace.presets)
seed_table = guard(_pickplace.seed_table)
parse_seeds = guard(_pickplace.parse_seeds)
finished_run = guard(_pickplace.finished_run)
observation_names = guard(_pickplace.observation_names)
observation_len = guard(_pickplace.observation_len)
goal_lens = guard(_pickplace.goal_lens)
decode_goals = guard(_pickplace.decode_goals)
#: Panics on purpose, for the test that every panic arrives as ``RuntimeError``.
force_panic = guard(_pickplace._force_panic)

MAX_OBJECTS: int = _pickplace.MAX_OBJECTS
MAX_LOCATIONS: int = _pickplace.MAX_LOCATIONS
__version__: str = _pickplace.__version__
