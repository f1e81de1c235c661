"""Column-wise decoding of many small, flat protobuf messages at once, with numpy.

A WOMD record holds tens of thousands of tiny messages (``ObjectState``: 91 per track;
``MapPoint``: one per polyline vertex). Materialising one Python message object per element is
what makes naive decoding slow, so ``decode_flat`` takes the elements' raw bytes (from a
``repeated bytes`` view of the field, see ``womd_proto``) and decodes them column by column.

``decode_at`` does the same for elements that already lie in one buffer (the elements of a
repeated field inside the serialized bytes of their parents), given their offsets and lengths,
so that not even a bytes object per element is made.

How: a serializer writes the fields of a message in a fixed order, so elements of the same
byte length nearly always share one *layout* (which field sits at which offset). Elements are
grouped by length; one element of each group is walked in Python to learn its layout; every
element of the group is then checked against that layout in one vectorized gather and
comparison (each tag byte, each length prefix and the continuation bits of each varint must
match) and decoded with one gather per field (fixed-width values are read through a view that
holds a value at every byte offset, since protobuf does not align them). An element that matches no layout found in its group is parsed
by the protobuf runtime itself, so the result always equals the runtime's reading: a known
field with an unexpected wire type is ignored like an unknown field, a repeated singular
scalar keeps its last value, and a repeated submessage (which protobuf merges) is left to the
runtime.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from longcomp_bench.errors import ScenarioFormatError
from longcomp_bench.typing import BoolArray

WIRE_VARINT: Final = 0
WIRE_FIXED64: Final = 1
WIRE_LENGTH: Final = 2
WIRE_FIXED32: Final = 5
KIND_WIRE_TYPE: Final = {
    "f8": WIRE_FIXED64, "f4": WIRE_FIXED32, "varint": WIRE_VARINT, "message": WIRE_LENGTH, "messages": WIRE_LENGTH,
}
_MAX_VARINT_BYTES: Final = 10
# Layouts tried per length group before the remaining elements go to the protobuf runtime.
_MAX_LAYOUTS_PER_LENGTH: Final = 4


@dataclass(frozen=True)
class _Entry:
    """One field occurrence in a walked element: where its tag, header and value lie."""

    field: int
    wire_type: int
    tag_start: int
    value_start: int  # first value byte (after the length prefix for wire type 2)
    value_len: int


@dataclass
class FlatColumns:
    """Decoded columns of ``n`` messages.

    Attributes:
        values: field number -> (n,) array: float64 for ``f8``, float32 for ``f4``, int64 (raw
            two's-complement varint) for ``varint``; for ``message`` an object array of the
            submessage bytes, for ``messages`` (a repeated submessage) an object array of
            tuples of bytes. Absent fields hold the proto2 default (0, b"" or ()).
        present: field number -> (n,) bool, whether the field was on the wire.
    """

    values: dict[int, np.ndarray]
    present: dict[int, BoolArray]


def _read_varint(data: bytes, pos: int, end: int) -> tuple[int, int] | None:
    """(value, position after it), or None when the varint runs past ``end`` or 10 bytes."""
    value = 0
    shift = 0
    for i in range(pos, min(end, pos + _MAX_VARINT_BYTES)):
        byte = data[i]
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, i + 1
        shift += 7
    return None


def _walk(data: bytes) -> list[_Entry] | None:
    """Field occurrences of one serialized message, or None if it is malformed or uses groups."""
    entries: list[_Entry] = []
    pos = 0
    end = len(data)
    while pos < end:
        tag = _read_varint(data, pos, end)
        if tag is None:
            return None
        key, value_pos = tag
        field, wire_type = key >> 3, key & 7
        if field == 0:
            return None
        if wire_type == WIRE_VARINT:
            item = _read_varint(data, value_pos, end)
            if item is None:
                return None
            entries.append(_Entry(field, wire_type, pos, value_pos, item[1] - value_pos))
            pos = item[1]
        elif wire_type in (WIRE_FIXED64, WIRE_FIXED32):
            size = 8 if wire_type == WIRE_FIXED64 else 4
            if value_pos + size > end:
                return None
            entries.append(_Entry(field, wire_type, pos, value_pos, size))
            pos = value_pos + size
        elif wire_type == WIRE_LENGTH:
            item = _read_varint(data, value_pos, end)
            if item is None or item[1] + item[0] > end:
                return None
            entries.append(_Entry(field, wire_type, pos, item[1], item[0]))
            pos = item[1] + item[0]
        else:
            return None
    return entries


def _effective_entries(entries: list[_Entry], fields: Mapping[int, str]) -> dict[int, list[_Entry]] | None:
    """The occurrences protobuf would use for each requested field; None if it would merge.

    A singular field keeps its last occurrence, a repeated submessage all of them in order.
    """
    chosen: dict[int, list[_Entry]] = {}
    for entry in entries:
        kind = fields.get(entry.field)
        if kind is None or KIND_WIRE_TYPE[kind] != entry.wire_type:
            continue  # unknown field, or a wire-type mismatch that the runtime also skips
        if kind == "messages":
            chosen.setdefault(entry.field, []).append(entry)
        elif kind == "message" and entry.field in chosen:
            return None
        else:
            chosen[entry.field] = [entry]
    return chosen


def _layout_check(entries: list[_Entry], template: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Columns that fix a layout: (header columns, their bytes, continuation columns, last columns)."""
    header: list[int] = []
    cont: list[int] = []
    last: list[int] = []
    for e in entries:
        if e.wire_type == WIRE_VARINT:
            header.extend(range(e.tag_start, e.value_start))
            cont.extend(range(e.value_start, e.value_start + e.value_len - 1))
            last.append(e.value_start + e.value_len - 1)
        else:
            # For wire type 2 this includes the length prefix, so equal bytes mean equal lengths.
            header.extend(range(e.tag_start, e.value_start))
    header_cols = np.asarray(header, dtype=np.intp)
    return header_cols, template[header_cols], np.asarray(cont, dtype=np.intp), np.asarray(last, dtype=np.intp)


def _layout_matches(
    buffer: np.ndarray, at: np.ndarray, header_cols: np.ndarray, header_bytes: np.ndarray, cont_cols: np.ndarray,
    last_cols: np.ndarray,
) -> BoolArray:
    """(M,) whether the element at each ``buffer[at]`` has the layout: its header bytes equal, its
    varint bytes continued (high bit set) and ended (clear) at the same columns.

    Every checked byte becomes (column, mask, value) with ``byte & mask == value``; the gathered
    bytes of a row are packed 8 to a uint64, so a row is checked in one or two comparisons.
    """
    cols = np.concatenate([header_cols, cont_cols, last_cols])
    masks = np.concatenate([np.full(header_cols.size, 0xFF), np.full(cont_cols.size + last_cols.size, 0x80)])
    wanted = np.concatenate([header_bytes, np.full(cont_cols.size, 0x80), np.zeros(last_cols.size)])
    if cols.size == 0:
        return np.ones(at.shape[0], dtype=bool)
    pad = -cols.size % 8  # padding columns check nothing (mask 0)
    cols = np.concatenate([cols, np.zeros(pad, dtype=cols.dtype)])
    masks = np.concatenate([masks, np.zeros(pad)]).astype(np.uint8).view("<u8")
    wanted = np.concatenate([wanted, np.zeros(pad)]).astype(np.uint8).view("<u8")
    packed = buffer[at[:, None] + cols].view("<u8")
    ok = (packed & masks) == wanted
    return ok[:, 0] if ok.shape[1] == 1 else ok.all(axis=1)


def _varint_values(buffer: np.ndarray, at: np.ndarray, length: int) -> np.ndarray:
    """(M,) int64 values of the varints of ``length`` bytes starting at ``buffer[at]``."""
    if length == 1:  # the common case: a value below 128
        return buffer[at].astype(np.int64)
    value = np.zeros(at.shape[0], dtype=np.uint64)
    for k in range(length):
        value |= (buffer[at + k].astype(np.uint64) & np.uint64(0x7F)) << np.uint64(7 * k)
    return value.view(np.int64)


def unaligned_view(buffer: np.ndarray, dtype: str) -> np.ndarray:
    """A read-only view holding the value of ``dtype`` that starts at every byte of ``buffer``.

    Indexing it with byte offsets reads fixed-width little-endian values wherever they lie
    (protobuf does not align them), one gather per field for all elements.
    """
    width = np.dtype(dtype).itemsize
    return np.ndarray(shape=(max(buffer.size - width + 1, 0),), dtype=dtype, buffer=buffer, strides=(1,))


def decode_flat(
    parts: Sequence[bytes],
    fields: Mapping[int, str],
    message_class: Any,
    what: str,
) -> FlatColumns:
    """Decode ``len(parts)`` serialized messages of one flat type into columns.

    Args:
        parts: each element's serialized bytes.
        fields: field number -> kind (``"f8"`` double, ``"f4"`` float, ``"varint"`` any varint
            scalar, ``"message"`` a submessage kept as bytes, ``"messages"`` a repeated
            submessage kept as a tuple of bytes).
        message_class: the protobuf class of the element, for elements no layout covers.
        what: name of the elements in error messages (e.g. ``"scenario 637f...: track state"``).

    Returns:
        The decoded columns, in the order of ``parts``.

    Raises:
        ScenarioFormatError: an element the protobuf runtime cannot parse either, naming
            ``what`` and the element's position.
    """
    n = len(parts)
    lengths = np.fromiter(map(len, parts), dtype=np.int64, count=n)
    buffer = np.frombuffer(b"".join(parts), dtype=np.uint8)
    starts = np.cumsum(lengths) - lengths
    return decode_at(buffer, starts, lengths, fields, message_class, what)


def decode_at(
    buffer: np.ndarray,
    starts: np.ndarray,
    lengths: np.ndarray,
    fields: Mapping[int, str],
    message_class: Any,
    what: str,
) -> FlatColumns:
    """Decode the serialized messages ``buffer[starts[i] : starts[i] + lengths[i]]`` into columns.

    The same as ``decode_flat`` for elements that lie in one buffer already (for example the
    elements of a repeated field inside their parents' bytes), without a bytes object each.

    Args:
        buffer: (B,) uint8 bytes holding every element.
        starts: (n,) int64 offset of each element in ``buffer``.
        lengths: (n,) int64 byte length of each element.
        fields, message_class, what: as for ``decode_flat``.

    Returns:
        The decoded columns, in the order of ``starts``.

    Raises:
        ScenarioFormatError: an element the protobuf runtime cannot parse either.
    """
    n = int(starts.shape[0])
    values: dict[int, np.ndarray] = {}
    present: dict[int, BoolArray] = {}
    for number, kind in fields.items():
        if kind in ("message", "messages"):
            column = np.empty(n, dtype=object)
            column.fill(b"" if kind == "message" else ())
            values[number] = column
        else:
            values[number] = np.zeros(n, dtype={"f8": np.float64, "f4": np.float32, "varint": np.int64}[kind])
        present[number] = np.zeros(n, dtype=bool)
    if n == 0:
        return FlatColumns(values, present)

    starts = np.asarray(starts, dtype=np.int64)
    lengths = np.asarray(lengths, dtype=np.int64)
    if lengths.min() == lengths.max():
        groups = [np.arange(n)]
    else:
        order = np.argsort(lengths, kind="stable")
        sorted_lengths = lengths[order]
        cuts = np.flatnonzero(sorted_lengths[1:] != sorted_lengths[:-1]) + 1
        groups = np.split(order, cuts)
    views: dict[str, np.ndarray] = {}
    leftover: list[np.ndarray] = []
    for rows in groups:
        width = int(lengths[rows[0]])
        at = starts[rows]
        for _ in range(_MAX_LAYOUTS_PER_LENGTH):
            first = int(at[0])
            template = buffer[first : first + width]
            entries = _walk(template.tobytes())
            chosen = _effective_entries(entries, fields) if entries is not None else None
            if chosen is None:
                break
            match = _layout_matches(buffer, at, *_layout_check(entries, template))
            if match.all():
                _extract(buffer, at, rows, chosen, fields, values, present, views)
                rows = rows[:0]
                break
            _extract(buffer, at[match], rows[match], chosen, fields, values, present, views)
            rows, at = rows[~match], at[~match]
        if rows.size:
            leftover.append(rows)
    if leftover:
        rows = np.sort(np.concatenate(leftover))
        parts = {int(r): buffer[starts[r] : starts[r] + lengths[r]].tobytes() for r in rows.tolist()}
        _decode_with_runtime(parts, rows, fields, message_class, what, values, present)
    return FlatColumns(values, present)


def _extract(
    buffer: np.ndarray,
    at: np.ndarray,
    rows: np.ndarray,
    chosen: dict[int, list[_Entry]],
    fields: Mapping[int, str],
    values: dict[int, np.ndarray],
    present: dict[int, BoolArray],
    views: dict[str, np.ndarray],
) -> None:
    """Write the fields of the elements at ``buffer[at]`` (one layout) into rows ``rows`` of the columns."""
    for number, entries in chosen.items():
        kind = fields[number]
        entry = entries[-1]
        if kind in ("f8", "f4"):
            view = views.get(kind)
            if view is None:
                view = views[kind] = unaligned_view(buffer, "<" + kind)
            values[number][rows] = view[at + entry.value_start]
        elif kind == "varint":
            values[number][rows] = _varint_values(buffer, at + entry.value_start, entry.value_len)
        else:
            pieces = [
                [buffer[a : a + e.value_len].tobytes() for a in (at + e.value_start).tolist()]
                for e in entries
            ]
            column = values[number]
            if kind == "message":
                for row, piece in zip(rows.tolist(), pieces[0]):
                    column[row] = piece
            else:
                for row, group in zip(rows.tolist(), zip(*pieces)):
                    column[row] = group
        present[number][rows] = True


def _decode_with_runtime(
    parts: Mapping[int, bytes],
    rows: np.ndarray,
    fields: Mapping[int, str],
    message_class: Any,
    what: str,
    values: dict[int, np.ndarray],
    present: dict[int, BoolArray],
) -> None:
    """Elements no layout covered: parse each with the protobuf runtime (exact semantics)."""
    from google.protobuf.message import DecodeError

    by_number = message_class.DESCRIPTOR.fields_by_number
    for row in rows.tolist():
        try:
            message = message_class.FromString(parts[row])
        except DecodeError as exc:
            raise ScenarioFormatError(f"{what} {row}: malformed protobuf ({exc})") from exc
        for number, kind in fields.items():
            name = by_number[number].name
            if kind == "messages":
                items = tuple(item.SerializeToString() for item in getattr(message, name))
                values[number][row] = items
                present[number][row] = bool(items)
                continue
            if not message.HasField(name):
                continue
            value = getattr(message, name)
            values[number][row] = value.SerializeToString() if kind == "message" else value
            present[number][row] = True
