"""Compile a run's own objects with numba: the driver, controller and safety layer of
:func:`hapticd.runs.offline.run_wall_hit`, stepped by their own methods.

numba compiles the very functions the classes define (``Levant.update``,
``DeltaPPC.velocity``, ``VirtualWall.force``, ``WallHitController.step``,
``Safety.limit``, ``SimDriver.read`` …): the same code objects, not a copy. Each object
becomes a numpy record of its numeric attributes (nested records for the objects it
holds), and a method call on a record dispatches, by the record's type, to the compiled
method of the object's class. So a new estimator kind, or a new protocol, plugs in with
nothing to write here, as long as its per-sample methods use plain numbers and ``math``.
A list of floats (a delay line) becomes an array field of its length, written in place.

An object may choose a method for itself when it opens (the sim driver's device model
puts ``_read_model`` in place of ``read``): when the replacement is one of the object's
own class's methods, its record stands for a subclass with that method in place, so the
compiled run calls what the Python object would. Any other replacement cannot be
followed (:func:`swapped_methods` names it).

A method numba cannot compile (one that formats a fault message, sleeps or raises: the
paths off the fast path) becomes a stub that raises :class:`OffFastPath`; that ends the
point there, and the caller asks the Python object what happened.
"""

from __future__ import annotations

import types as pytypes
from typing import Any

import numpy as np

__all__ = ["struct_dtype", "to_record", "from_record", "swapped_methods", "jit_function",
           "OffFastPath"]


class OffFastPath(Exception):
    """A compiled run reached a method only the Python object can run (a fault)."""


_CLASSES: dict[Any, type] = {}  # numba Record type -> the Python class it stands for
_JITTED: dict[Any, Any] = {}  # plain function -> its numba dispatcher
_OVERLOADED: set[str] = set()  # method names with a Record overload registered
_DTYPES: dict[tuple, np.dtype] = {}  # layout -> record dtype
_TUPLES: set[tuple[str, int]] = set()  # (name, length) of the float tuples overloaded
_TUPLE = "__item"  # name__item0, name__item1, ...: the fields holding a tuple attribute


def _is_object(value: Any) -> bool:
    """One of the run's boxes or parameter sets (control, drivers), not a config."""
    return type(value).__module__.startswith(("hapticd.control.", "hapticd.drivers.")) \
        and hasattr(value, "__dict__")


def _layout(obj: Any) -> tuple[tuple, tuple]:
    """(shape, values) of ``obj``: what :func:`struct_dtype` keeps of it, and the values in
    that order (nested tuples for nested objects): its bool/int/float attributes, float
    tuples as one field per item, hapticd boxes as nested records; anything else
    (strings, configs, None) is left out, so a method that reads it will not compile."""
    d = vars(obj)
    key = (type(obj), tuple(d), tuple(map(type, d.values())))
    plan = _PLANS.get(key)
    if plan is None:
        plan = _PLANS[key] = _plan(obj)
    scalars, scalar_shape, tuples, nested, _, lists, cls = plan
    values = list(scalars(d)) if scalars is not None else []
    if cls is not type(obj):  # the subclass's mark (see _plan)
        values.append(True)
    shape = list(scalar_shape)
    for name in tuples:  # one field per item, as many as this object's tuple has
        items = d[name]
        if (name, len(items)) not in _TUPLES:
            _overload_tuple(name, len(items))
        shape += [(f"{name}{_TUPLE}{i}", float) for i in range(len(items))]
        values.extend(items)
    for name in lists:
        shape.append((name, (_LIST, len(d[name]))))
        values.append(d[name])
    for name in nested:
        sub_shape, sub_values = _layout(d[name])
        shape.append((name, sub_shape))
        values.append(sub_values)
    return (cls, tuple(shape)), tuple(values)


_PLANS: dict[tuple, tuple] = {}
_LIST = "list"  # shape of a list of floats: (_LIST, length)
_MARK = "_swapped__"  # a record's field naming the methods its class has in place


def _plan(obj: Any) -> tuple:
    """How to read the state of objects shaped like ``obj``: a getter of its numbers, their
    fields, its float tuples, its nested boxes, the methods it has replaced
    for itself that the compiled code cannot follow (not one of its class's), its lists
    of floats, and the class its record stands for (see the module docstring)."""
    from operator import itemgetter

    names, shape, tuples, nested, swapped, lists, honoured = [], [], [], [], [], [], []
    cls = type(obj)
    for name, value in vars(obj).items():
        kind = type(value)
        if callable(value) and hasattr(cls, name):
            own = getattr(cls, getattr(value, "__name__", ""), None)
            if getattr(value, "__self__", None) is obj and own is not None \
                    and getattr(value, "__func__", None) is own:
                honoured.append((name, own))
            else:
                swapped.append(name)
        elif kind is bool or kind is float or kind is int:
            names.append(name)
            shape.append((name, kind))
        elif kind is tuple and value and all(type(v) is float for v in value):
            tuples.append(name)
        elif kind is list and all(type(v) is float for v in value):
            lists.append(name)
        elif _is_object(value):
            nested.append(name)
    if honoured:  # a field of its own, so that the record type is the subclass's alone
        cls = _subclass(cls, tuple(honoured))
        shape.append((_MARK + "__".join(name for name, _ in honoured), bool))
    if len(names) == 1:
        one = names[0]
        getter = lambda d: (d[one],)  # noqa: E731
    else:
        getter = itemgetter(*names) if names else None
    return (getter, tuple(shape), tuple(tuples), tuple(nested), tuple(sorted(swapped)),
            tuple(lists), cls)


_SUBCLASSES: dict[tuple, type] = {}


def _subclass(cls: type, methods: tuple) -> type:
    """``cls`` with each (name, function) of ``methods`` in place of its own ``name``."""
    key = (cls, methods)
    sub = _SUBCLASSES.get(key)
    if sub is None:
        label = "_".join(f"{name}_as{fn.__name__}" for name, fn in methods)
        sub = _SUBCLASSES[key] = type(f"{cls.__name__}_{label}", (cls,),
                                      {"__module__": cls.__module__,
                                       **{name: fn for name, fn in methods}})
    return sub


def swapped_methods(obj: Any) -> list[str]:
    """The methods ``obj`` (or a box it holds) replaced for itself, as ``Type.name``: a
    compiled run would call the class's instead. (Read from the cached layout plan, so
    cheap for every point of a sweep.)"""
    d = vars(obj)
    plan = _PLANS.get((type(obj), tuple(d), tuple(map(type, d.values()))))
    if plan is None:
        _layout(obj)
        return swapped_methods(obj)
    out = [f"{type(obj).__name__}.{name}" for name in plan[4]]
    for name in plan[3]:
        out += swapped_methods(d[name])
    return out


_NUMPY = {bool: np.bool_, int: np.int64, float: np.float64}


def _dtype(shape: tuple) -> np.dtype:
    dtype = _DTYPES.get(shape)
    if dtype is None:
        cls, fields = shape
        dtype = np.dtype([(name, np.float64, (kind[1],)) if type(kind) is tuple and kind[0] == _LIST else
                          (name, _NUMPY[kind] if kind in _NUMPY else _dtype(kind))
                          for name, kind in fields], align=True)
        _DTYPES[shape] = dtype
        _register(cls, dtype)
    return dtype


def struct_dtype(obj: Any) -> np.dtype:
    """The record layout of ``obj`` (see :func:`_layout`)."""
    return _dtype(_layout(obj)[0])


def to_record(obj: Any) -> np.ndarray:
    """A one-element record array holding ``obj``'s state (``arr[0]`` goes to numba)."""
    shape, values = _layout(obj)
    arr = np.empty(1, _dtype(shape))
    arr[0] = values
    return arr


def from_record(obj: Any, rec: np.void) -> None:
    """Put a record's values back into ``obj`` (what a compiled run changed): the inverse
    of :func:`to_record`."""
    plain, nested, tuples, lists = _unplan(rec.dtype)
    d = vars(obj)
    values = rec.item()  # Python bool/int/float, as the attributes were
    for i, name in plain:
        d[name] = values[i]
    for name in nested:
        from_record(d[name], rec[name])
    for name, fields in tuples:
        d[name] = tuple(values[i] for i in fields)
    for name in lists:
        d[name][:] = rec[name].tolist()


_UNPLANS: dict[np.dtype, tuple] = {}


def _unplan(dtype: np.dtype) -> tuple:
    """(index, name) of the plain fields, the nested records' names, (name, indices) of
    the float tuples, and the lists of records of ``dtype``."""
    plan = _UNPLANS.get(dtype)
    if plan is None:
        plain, nested, tuples, lists = [], [], {}, []
        for i, name in enumerate(dtype.names):
            if dtype[name].names is not None:
                nested.append(name)
            elif dtype[name].shape:
                lists.append(name)
            elif _TUPLE in name:
                tuples.setdefault(name.split(_TUPLE)[0], []).append(i)
            elif not name.startswith(_MARK):
                plain.append((i, name))
        plan = _UNPLANS[dtype] = (plain, nested, list(tuples.items()), lists)
    return plan


def _register(cls: type, dtype: np.dtype) -> None:
    from numba import from_dtype

    _CLASSES[from_dtype(dtype)] = cls
    for klass in cls.__mro__:
        for name, member in vars(klass).items():
            if isinstance(member, pytypes.FunctionType) and not name.startswith("__"):
                _overload(name)


def jit_function(fn: Any, cache: bool = False, entry: bool = False) -> Any:
    """``fn`` compiled by numba, with the plain functions it calls compiled too (the same
    code object, its globals pointing at their compiled forms). ``entry``: called from
    Python (the loop); the rest are called from compiled code only."""
    done = _JITTED.get(fn)
    if done is not None:
        return done
    from numba import njit

    g = dict(fn.__globals__)
    for name in fn.__code__.co_names:
        value = g.get(name)
        if isinstance(value, pytypes.FunctionType):
            g[name] = jit_function(value)
    clone = pytypes.FunctionType(fn.__code__, g, fn.__name__, fn.__defaults__,
                                 fn.__closure__)
    # only an entry is called from Python: the rest need no wrappers (~10 % less compile)
    options = {} if entry else {"no_cpython_wrapper": True, "no_cfunc_wrapper": True}
    done = _JITTED[fn] = njit(clone, cache=cache, inline=_INLINE, **options)
    return done


# numba inlines the compiled methods into the tick loop (measured a little faster than
# calls; compiling takes longer, once: the result is cached on disk).
_INLINE = "always"
_MAX_ARGS = 8  # positional arguments a compiled method may take, after self


def _overload(name: str) -> None:
    """``rec.name(...)`` on a record calls the compiled method ``name`` of the record's
    class. One overload per name serves every class (numba lowers a method call by name
    and type, and all records are one type class), so its signature takes up to
    ``_MAX_ARGS`` arguments, and the implementation passes on those given."""
    if name in _OVERLOADED:
        return
    _OVERLOADED.add(name)
    names = [f"a{i}" for i in range(_MAX_ARGS)]
    sig = "rec, " + ", ".join(f"{a}=None" for a in names)
    src = [f"def typer({sig}):",
           f"    given = _given(({', '.join(names)},))",
           f"    jitted = _resolve(rec, {name!r}, (rec,) + given)",
           "    if jitted is None:",
           "        return None",
           "    n = len(given) if jitted is not _STUB else -1",
           f"    return _IMPLS[n](jitted, _symbol(rec, {name!r}, n))"]
    ns: dict[str, Any] = {"_given": _given, "_resolve": _resolve, "_STUB": _STUB,
                          "_IMPLS": _impl_makers(sig, names), "_symbol": _symbol}
    exec("\n".join(src), ns)
    _guarded(name, ns["typer"], method=True)


def _given(args: tuple) -> tuple:
    """The numba types of the arguments a call gave (up to the first one left out)."""
    from numba import types

    out = []
    for a in args:
        if a is None or isinstance(a, (types.Omitted, types.NoneType)):
            break
        out.append(a)
    return tuple(out)


def _symbol(rec: Any, name: str, n: int) -> str:
    """A name for a generated implementation, unique to its record type and method.
    numba names compiled code by module, name and a counter that restarts in every
    process; code loaded from its disk cache keeps the names it was saved with, so two
    generated functions both called ``impl`` could meet under one name and one of them
    run in place of the other."""
    import hashlib

    digest = hashlib.sha1(f"{rec}|{name}|{n}".encode()).hexdigest()[:16]
    return f"{_CLASSES[rec].__name__}_{name.strip('_')}_{n if n >= 0 else 'stub'}_{digest}"


_MAKERS: dict[int, Any] = {}


def _impl_makers(sig: str, names: list[str]) -> dict[int, Any]:
    """For each count n of arguments given, a function making the implementation that
    calls the compiled method with those n; -1: a stub that raises OffFastPath."""
    if not _MAKERS:
        for n in range(-1, len(names) + 1):
            body = "raise OffFastPath()" if n < 0 else \
                f"return jitted({', '.join(['rec'] + names[:n])})"
            ns: dict[str, Any] = {"OffFastPath": OffFastPath}
            exec(f"def make(jitted, symbol):\n    def impl({sig}):\n        {body}\n"
                 f"    impl.__name__ = impl.__qualname__ = symbol\n"
                 f"    impl.__module__ = {__name__!r}\n"
                 f"    return impl\n", ns)
            _MAKERS[n] = ns["make"]
    return _MAKERS


_STUB = object()


def _resolve(rec: Any, name: str, argtypes: tuple) -> Any:
    """The compiled method ``name`` for this record type and these argument types;
    ``_STUB`` when numba cannot compile it; None when ``rec`` is not one of ours."""
    cls = _CLASSES.get(rec)
    if cls is None or name in rec.fields:
        return None
    jitted = jit_function(getattr(cls, name))
    try:
        jitted.compile(argtypes)
    except Exception:  # numba's typing or bytecode errors: not compilable, off the fast path
        return _STUB
    return jitted


def _overload_tuple(name: str, n: int) -> None:
    """``rec.name`` reads the fields ``name__item0`` … as a tuple of ``n`` floats, so
    that ``a, b = self.name`` compiles as written."""
    key = f"{name}{_TUPLE}{n}"
    _TUPLES.add((name, n))
    if key in _OVERLOADED:
        return
    _OVERLOADED.add(key)
    from numba import njit

    items = ", ".join(f"rec.{name}{_TUPLE}{i}" for i in range(n))
    ns: dict[str, Any] = {}
    exec(f"def get(rec):\n    return ({items},)\n", ns)
    ns["get"].__name__ = ns["get"].__qualname__ = f"tuple_{name.strip('_')}_{n}"
    ns["get"].__module__ = __name__
    get = njit(ns["get"])
    last, beyond = f"{name}{_TUPLE}{n - 1}", f"{name}{_TUPLE}{n}"

    def typer(rec):  # this length's only (the 10 or the 12 coefficients of a model)
        fields = getattr(rec, "fields", {})
        if last not in fields or beyond in fields:
            return None

        def impl(rec):
            return get(rec)
        impl.__name__ = impl.__qualname__ = _symbol(rec, name, n)  # see _symbol
        return impl

    _guarded(name, typer, method=False)


def _guarded(name: str, typer: Any, method: bool) -> None:
    """Register ``typer`` for ``rec.name`` on records, as numba's overload_method /
    overload_attribute do, except that it stands aside for records not of ours and for
    records with a field of that name (``ConstantForce.force`` is a number,
    ``VirtualWall.force`` a method)."""
    from numba import types
    from numba.core.typing.templates import (infer_getattr, make_overload_attribute_template,
                                             make_overload_method_template)
    from numba.extending import overload

    if method:
        base = make_overload_method_template(types.Record, name, typer, inline=_INLINE,
                                             prefer_literal=False)
    else:
        base = make_overload_attribute_template(types.Record, name, typer)

    class Guarded(base):
        def _resolve(self, typ, attr):
            if attr in typ.fields or typ not in _CLASSES:
                return None
            return super()._resolve(typ, attr)

    infer_getattr(Guarded)
    overload(typer)(typer)
