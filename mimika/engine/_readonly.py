"""Read-only dicts and lists for the mappings that frozen records hand out (not public).

A frozen dataclass stops ``rig.provenance = ...`` but not ``rig.provenance["parameters"]["falloff"]
= 3``, which would change what a later save, USD export or job report reads. The records that
hold a JSON-like mapping (``Rig.provenance``, ``Retarget.report``, ``MarkerLayout.groups`` and
``fiducials``, ``ShapeCurves.parameters`` and ``solver``) keep it as :func:`read_only` makes it:
the same values in :class:`ReadOnlyDict` and :class:`ReadOnlyList`, whose mutators raise
``TypeError``.

They subclass ``dict`` and ``list`` rather than wrapping them (``types.MappingProxyType``, tuples):
``json.dumps`` writes them exactly as the plain containers, byte for byte, with no conversion at
each place a record is written out; they compare equal to plain dicts and lists (a loaded rig's
provenance equals the saved one's); and ``isinstance(x, dict)`` checks keep working. ``copy()``
gives a plain, editable copy, nested values too; ``copy.deepcopy`` and pickle give read-only
ones.
"""

from __future__ import annotations

__all__ = ["ReadOnlyDict", "ReadOnlyList", "read_only", "editable"]


def _refuse(self, *args, **kwargs):
    raise TypeError(f"this {type(self).__bases__[0].__name__} belongs to a frozen record and is read-only; "
                    "its .copy() is an editable one")


class ReadOnlyDict(dict):
    """A dict whose contents cannot change; nested dicts and lists are read-only too."""

    __slots__ = ()

    def __init__(self, *args, **kwargs) -> None:
        super().__init__((k, read_only(v)) for k, v in dict(*args, **kwargs).items())

    __setitem__ = __delitem__ = __ior__ = _refuse
    clear = pop = popitem = setdefault = update = _refuse

    def copy(self) -> dict:
        """A plain dict of one's own, nested values made plain (editable) too."""
        return editable(self)

    def __reduce__(self):
        return type(self), (dict(self),)


class ReadOnlyList(list):
    """A list whose contents cannot change; nested dicts and lists are read-only too."""

    __slots__ = ()

    def __init__(self, iterable=()) -> None:
        super().__init__(read_only(v) for v in iterable)

    __setitem__ = __delitem__ = __iadd__ = __imul__ = _refuse
    append = extend = insert = pop = remove = clear = sort = reverse = _refuse

    def copy(self) -> list:
        """A plain list of one's own, nested values made plain (editable) too."""
        return editable(self)

    def __reduce__(self):
        return type(self), (list(self),)


def read_only(value):
    """``value`` with every dict and list in it (through tuples too) made read-only, as new
    containers: a later change to the caller's own dict does not reach the record. Other values
    (numbers, strings, None, arrays) are kept as they are."""
    if isinstance(value, (ReadOnlyDict, ReadOnlyList)):
        return value
    if isinstance(value, dict):
        return ReadOnlyDict(value)
    if isinstance(value, list):
        return ReadOnlyList(value)
    if type(value) is tuple:
        return tuple(read_only(v) for v in value)
    return value


def editable(value):
    """``value`` with every read-only dict and list in it made a plain one (new containers)."""
    if isinstance(value, dict):
        return {k: editable(v) for k, v in value.items()}
    if isinstance(value, list):
        return [editable(v) for v in value]
    if type(value) is tuple:
        return tuple(editable(v) for v in value)
    return value
