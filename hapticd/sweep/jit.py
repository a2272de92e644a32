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

An object may also hold a faster Python form of one of its class's methods, an
instance attribute marked ``__compiled_as__`` (that method; a scene's ``force`` with its
constants as literals, :mod:`hapticd.control.scene_inline`): the compiled run calls the
class's method, of which it is the same operations.

A method numba cannot compile (one that formats a fault message, sleeps or raises: the
paths off the fast path) becomes a stub that raises :class:`OffFastPath`; that ends the
point there, and the caller asks the Python object what happened.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hapticd.sweep.jit_methods import CLASSES as _CLASSES
from hapticd.sweep.jit_methods import TUPLE as _TUPLE
from hapticd.sweep.jit_methods import OffFastPath, install, jit_function

__all__ = ["struct_dtype", "to_record", "from_record", "swapped_methods", "jit_function",
           "OffFastPath"]


_DTYPES: dict[tuple, np.dtype] = {}  # layout -> record dtype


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
            if getattr(value, "__compiled_as__", None) is getattr(cls, name):
                continue  # the class's method in a faster Python form: compiled as it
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
        dtype = np.dtype([(name, np.float64, (kind[1],)) if _is_list(kind) else
                          (name, _NUMPY[kind] if kind in _NUMPY else _dtype(kind))
                          for name, kind in fields], align=True)
        _DTYPES[shape] = dtype
        _register(cls, dtype)
    return dtype


def _is_list(kind: Any) -> bool:
    return type(kind) is tuple and kind[0] == _LIST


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

    install()
    _CLASSES[from_dtype(dtype)] = cls
