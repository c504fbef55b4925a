"""Named fields of one flat float64 vector (a discrete state, a command port, a parameter
block), so that no code addresses it by hand-numbered slices.

    STATE = Layout(primed=1, tau=7, hold=9)
    STATE.size            # 17
    STATE.tau             # slice(1, 8)
    STATE.at("primed")    # 0: the index of a one-entry field
    STATE.offset("hold")  # 8: for compiled code, which takes ints (module constants)
"""

from __future__ import annotations


class Layout:
    """Fields in declaration order, each a contiguous block of the given size."""

    def __init__(self, **sizes: int):
        self._slices: dict[str, slice] = {}
        offset = 0
        for name, size in sizes.items():
            if int(size) < 1:
                raise ValueError(f"Layout field {name!r} must have size >= 1, got {size}")
            self._slices[name] = slice(offset, offset + int(size))
            offset += int(size)
        self.size = offset

    def __getattr__(self, name: str) -> slice:
        try:
            return self.__dict__["_slices"][name]
        except KeyError:
            raise AttributeError(f"no field {name!r}; the layout has "
                                 f"{list(self.__dict__.get('_slices', {}))}") from None

    def offset(self, name: str) -> int:
        return getattr(self, name).start

    def at(self, name: str) -> int:
        """The index of a one-entry field."""
        sl = getattr(self, name)
        if sl.stop - sl.start != 1:
            raise ValueError(f"field {name!r} has {sl.stop - sl.start} entries, not 1")
        return sl.start

    def names(self) -> list[str]:
        return list(self._slices)

    def split(self, vector) -> dict:
        """{field: its entries} of a vector of this layout (one-entry fields as floats)."""
        if len(vector) != self.size:
            raise ValueError(f"a vector of this layout has {self.size} entries, got {len(vector)}")
        return {name: (float(vector[sl.start]) if sl.stop - sl.start == 1 else vector[sl])
                for name, sl in self._slices.items()}
