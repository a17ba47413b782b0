"""``StrEnum``: enum members that are their string values wherever they are printed or written.

The names labrig records and prints — interlocks, stop requests, the law's phases, the loop's
states — are enums of this kind, in the style of python-can's ``BusState``. A member is a
``str`` equal to its value, so it compares, hashes, joins and serialises (``json.dumps``) as that
string does; ``str()`` and ``format()`` give the value too, as ``enum.StrEnum`` does (a plain
``(str, Enum)`` member formats as ``Interlock.LIMIT_CYCLE`` on Python 3.11+, and
``enum.StrEnum`` does not exist on 3.10). ``repr()`` still names the member, for debugging.
Imports nothing of labrig: every layer may use it.
"""

from __future__ import annotations

import enum

__all__ = ["StrEnum"]


class StrEnum(str, enum.Enum):
    """A ``str`` enum whose members print and format as their values (``enum.StrEnum``)."""

    __str__ = str.__str__
    __format__ = str.__format__
