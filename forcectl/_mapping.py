"""An immutable, picklable mapping (internal).

``types.MappingProxyType`` cannot be pickled, and anatomies, twin states and
results cross process boundaries (Dask workers), so read-only mappings use this.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import TypeVar

__all__ = ["ReadOnlyMapping"]

_V = TypeVar("_V")


class ReadOnlyMapping(Mapping[str, _V]):
    """An immutable, picklable name -> value mapping (item assignment raises TypeError)."""

    __slots__ = ("_data",)

    def __init__(self, data: Mapping[str, _V]):
        self._data = dict(data)

    def __getitem__(self, key: str) -> _V:
        return self._data[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def __repr__(self) -> str:
        return f"ReadOnlyMapping({self._data!r})"

    def __reduce__(self) -> tuple[type[ReadOnlyMapping[_V]], tuple[dict[str, _V]]]:
        return (ReadOnlyMapping, (self._data,))
