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

from hapticd.sweep.jit_methods import TUPLE as _TUPLE
from hapticd.sweep.jit_methods import OffFastPath, jit_function, register

__all__ = ["struct_dtype", "record_values", "to_record", "from_record", "packing", "Packing",
           "swapped_methods", "left_out", "jit_function", "OffFastPath"]


_DTYPES: dict[tuple, np.dtype] = {}  # shape (_layout) -> record dtype


def _is_object(value: Any) -> bool:
    """One of the run's boxes or parameter sets (control, drivers), not a config."""
    return type(value).__module__.startswith(("hapticd.control.", "hapticd.drivers.")) \
        and hasattr(value, "__dict__")


def _layout(obj: Any) -> tuple:
    """The shape of ``obj``'s record: what :func:`struct_dtype` keeps of it: its
    bool/int/float attributes, float tuples as one field per item, lists of floats as
    arrays, hapticd boxes as nested records; anything else (strings, configs, None) is
    left out, so a method that reads it will not compile. (Asked once per
    :func:`_flat` key.)"""
    d = vars(obj)
    plan = _plan_of(obj)
    scalar_shape, tuples, nested, lists, cls = plan[1], plan[2], plan[3], plan[5], plan[6]
    shape = list(scalar_shape)
    for name in tuples:  # one field per item, as many as this object's tuple has
        shape += [(f"{name}{_TUPLE}{i}", float) for i in range(len(d[name]))]
    for name in lists:
        shape.append((name, (_LIST, len(d[name]))))
    for name in nested:
        shape.append((name, _layout(d[name])))
    return cls, tuple(shape)


def _plan_of(obj: Any) -> tuple:
    """The plan (:func:`_plan`) of objects of ``obj``'s class, attribute names and types:
    found by comparing those (cheaper than hashing them, for every object of a point)."""
    d = vars(obj)
    names, kinds = tuple(d), tuple(map(type, d.values()))
    plans = _PLANS.setdefault(type(obj), [])
    for known_names, known_kinds, plan in plans:
        if known_names == names and known_kinds == kinds:
            return plan
    plan = (*_plan(obj), len(_ALL_PLANS))
    _ALL_PLANS.append(plan)
    plans.append((names, kinds, plan))
    return plan


def _flat(obj: Any, out: list) -> tuple:
    """Append ``obj``'s record's values to ``out``, in the record's order (its fields,
    then its nested records' depth first); return a key of its record's layout."""
    d = vars(obj)
    plan = _plan_of(obj)
    scalars, _, tuples, nested, _, lists, _, _, number = plan
    if scalars is not None:
        out.extend(scalars(d))
    out.append(True)  # the class's mark (see _plan)
    sizes = []
    for name in tuples:
        items = d[name]
        sizes.append(len(items))
        out.extend(items)
    for name in lists:
        items = d[name]
        sizes.append(len(items))
        out.extend(items)
    if nested:
        return number, tuple(sizes), tuple(_flat(d[name], out) for name in nested)
    return number, tuple(sizes)


_PLANS: dict[type, list[tuple]] = {}  # class -> (names, types, plan) of its objects
_ALL_PLANS: list[tuple] = []  # plans by number (a plan's last item)
_LIST = "list"  # shape of a list of floats: (_LIST, length)
_MARK = "_class__"  # a record's field naming the class it stands for


def _plan(obj: Any) -> tuple:
    """How to read the state of objects shaped like ``obj``: a getter of its numbers, their
    fields, its float tuples, its nested boxes, the methods it has replaced
    for itself that the compiled code cannot follow (not one of its class's), its lists
    of floats, and the class its record stands for (see the module docstring)."""
    from operator import itemgetter

    names, shape, tuples, nested, swapped, lists, honoured = [], [], [], [], [], [], []
    left = []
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
        else:
            left.append(name)
    if honoured:
        cls = _subclass(cls, tuple(honoured))
    # a field naming the class, so that a record type stands for one class alone (two
    # classes of the same fields, a class and its subclass with methods in place)
    shape.append((_MARK + cls.__qualname__, bool))
    if len(names) == 1:
        one = names[0]
        getter = lambda d: (d[one],)  # noqa: E731
    else:
        getter = itemgetter(*names) if names else None
    return (getter, tuple(shape), tuple(tuples), tuple(nested), tuple(sorted(swapped)),
            tuple(lists), cls, tuple(left))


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
    return _plan_names(obj, 4)


def left_out(obj: Any) -> list[str]:
    """The attributes of ``obj`` (or a box it holds) that its record does not hold
    (strings, configs, None...), as ``Type.name``: a compiled run cannot change them,
    and an object rebuilt from its record alone would lack them."""
    return _plan_names(obj, 7)


def _plan_names(obj: Any, item: int) -> list[str]:
    """The names in item ``item`` of the plans of ``obj`` and the boxes it holds (its
    nested ones, item 3), as ``Type.name``."""
    d = vars(obj)
    plan = _plan_of(obj)
    out = [f"{type(obj).__name__}.{name}" for name in plan[item]]
    for name in plan[3]:
        out += _plan_names(d[name], item)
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
    return record_values(obj)[0]


_BY_KEY: dict[tuple, np.dtype] = {}  # _flat's key -> record dtype


def record_values(obj: Any) -> tuple[np.dtype, list]:
    """``obj``'s record layout and its values in order (:func:`packing` writes them)."""
    values: list = []
    key = _flat(obj, values)
    dtype = _BY_KEY.get(key)
    if dtype is None:
        dtype = _BY_KEY[key] = _dtype(_layout(obj))
    return dtype, values


def to_record(obj: Any) -> np.ndarray:
    """A one-element record array holding ``obj``'s state (``arr[0]`` goes to numba)."""
    dtype, values = record_values(obj)
    arr = np.zeros(dtype.itemsize, np.uint8).view(dtype)  # (np.zeros(1, dtype): slower)
    packing(dtype).pack_into(arr.view(np.uint8), 0, *values)
    return arr


def from_record(obj: Any, rec: np.void) -> None:
    """Put a record's values back into ``obj`` (what a compiled run changed): the inverse
    of :func:`to_record`."""
    pack = packing(rec.dtype)
    pack.set(obj, pack.unpack_from(rec.tobytes(), 0))


class Packing:
    """A record layout's values as bytes and back: ``pack_into(buffer, offset,
    *values)``, ``unpack_from(buffer, offset)`` (struct's, at the record's offsets, its
    padding zero), and ``set(obj, values)``: the values put back into ``obj``."""

    def __init__(self, dtype: np.dtype):
        leaves = _leaves(dtype)
        fmt, pos = ["="], 0
        for offset, code, n in leaves:
            fmt.append(f"{offset - pos}x" if offset > pos else "")
            fmt.append(f"{n}{code}")
            pos = offset + n * (1 if code == "?" else 8)
        fmt.append(f"{dtype.itemsize - pos}x" if dtype.itemsize > pos else "")
        import struct

        self._struct = struct.Struct("".join(fmt))
        self.pack_into = self._struct.pack_into
        self.unpack_from = self._struct.unpack_from
        self.set = _setter(dtype)


_PACKINGS: dict[np.dtype, Packing] = {}


def packing(dtype: np.dtype) -> Packing:
    p = _PACKINGS.get(dtype)
    if p is None:
        p = _PACKINGS[dtype] = Packing(dtype)
    return p


_CODES = {"f": "d", "i": "q", "b": "?"}


def _leaves(dtype: np.dtype, base: int = 0) -> list[tuple[int, str, int]]:
    """(offset, struct code, count) of each leaf field of ``dtype``, in order."""
    out = []
    for name in dtype.names:
        sub, offset = dtype.fields[name][:2]
        if sub.names is not None:
            out += _leaves(sub, base + offset)
        elif sub.shape:
            out.append((base + offset, _CODES[sub.base.kind], int(np.prod(sub.shape))))
        else:
            out.append((base + offset, _CODES[sub.kind], 1))
    return out


def _setter(dtype: np.dtype) -> Any:
    """A function putting the flat values of a record of ``dtype`` (its leaves in order,
    as :class:`Packing` unpacks them) back into an object: generated once per layout,
    one assignment per attribute (a sweep reads every point's meter back)."""
    lines = ["def put(obj, v):", "    d0 = obj.__dict__"]
    depth = [0]

    def walk(dt: np.dtype, d: str, i: int) -> int:
        tuples: dict[str, list[int]] = {}
        for name in dt.names:
            sub = dt[name]
            if sub.names is not None:
                depth[0] += 1
                inner = f"d{depth[0]}"
                lines.append(f"    {inner} = {d}[{name!r}].__dict__")
                i = walk(sub, inner, i)
            elif sub.shape:
                n = int(np.prod(sub.shape))
                lines.append(f"    {d}[{name!r}][:] = v[{i}:{i + n}]")
                i += n
            else:
                if _TUPLE in name:
                    tuples.setdefault(name.split(_TUPLE)[0], []).append(i)
                elif not name.startswith(_MARK):
                    lines.append(f"    {d}[{name!r}] = v[{i}]")
                i += 1
        for name, items in tuples.items():
            lines.append(f"    {d}[{name!r}] = ({', '.join(f'v[{k}]' for k in items)},)")
        return i

    walk(dtype, "d0", 0)
    ns: dict[str, Any] = {}
    exec("\n".join(lines), ns)
    return ns["put"]


def _register(cls: type, dtype: np.dtype) -> None:
    from numba import from_dtype

    register(from_dtype(dtype), cls)
