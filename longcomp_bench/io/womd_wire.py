"""Column-wise decoding of many small, flat protobuf messages at once, with numpy.

A WOMD record holds tens of thousands of tiny messages (``ObjectState``: 91 per track;
``MapPoint``: one per polyline vertex). Materialising one Python message object per element is
what makes naive decoding slow, so ``decode_flat`` takes the elements' raw bytes (from a
``repeated bytes`` view of the field, see ``womd_proto``) and decodes them column by column.
``decode_run`` does the same for evenly spaced elements that already lie in one buffer (a
repeated field inside its parent's serialized bytes), without even a bytes object per element.

How: a serializer writes the fields of a message in a fixed order, so elements of the same
byte length nearly always share one *layout* (which field sits at which offset). Elements are
grouped by length; one element of each group is walked in Python to learn its layout; every
element of the group is then checked against that layout in one vectorized comparison (each
tag byte, each length prefix and the continuation bits of each varint must match) and decoded
with fixed-offset numpy views. An element that matches no layout found in its group is parsed
by the protobuf runtime itself, so the result always equals the runtime's reading: a known
field with an unexpected wire type is ignored like an unknown field, a repeated singular
scalar keeps its last value, and a repeated submessage (which protobuf merges) is left to the
runtime.
"""

from __future__ import annotations

import operator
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
    "f8": WIRE_FIXED64,
    "f4": WIRE_FIXED32,
    "varint": WIRE_VARINT,
    "message": WIRE_LENGTH,
    "messages": WIRE_LENGTH,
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


def _layout_check(
    entries: list[_Entry], template: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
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
    return (
        header_cols,
        template[header_cols],
        np.asarray(cont, dtype=np.intp),
        np.asarray(last, dtype=np.intp),
    )


def _varint_values(block: np.ndarray, start: int, length: int) -> np.ndarray:
    """(M,) int64 values of the varints occupying ``block[:, start:start+length]`` (all same length)."""
    if length == 1:  # the common case: a value below 128
        return block[:, start].astype(np.int64)
    value = np.zeros(block.shape[0], dtype=np.uint64)
    for k in range(length):
        value |= (block[:, start + k].astype(np.uint64) & np.uint64(0x7F)) << np.uint64(7 * k)
    return value.view(np.int64)


def _empty_columns(n: int, fields: Mapping[int, str]) -> tuple[dict[int, np.ndarray], dict[int, BoolArray]]:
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
    return values, present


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
    values, present = _empty_columns(n, fields)
    if n == 0:
        return FlatColumns(values, present)

    lengths = np.fromiter(map(len, parts), dtype=np.int64, count=n)
    if lengths.min() == lengths.max():
        order = np.arange(n)
        sorted_parts = parts
    else:
        order = np.argsort(lengths, kind="stable")
        sorted_parts = operator.itemgetter(*order.tolist())(parts)  # n >= 2 here: a tuple
    # Sorting by length makes every length group one contiguous block of the joined buffer.
    buffer = np.frombuffer(b"".join(sorted_parts), dtype=np.uint8)
    sorted_lengths = lengths[order]
    group_starts = np.flatnonzero(np.r_[True, sorted_lengths[1:] != sorted_lengths[:-1]])
    group_ends = np.r_[group_starts[1:], n]
    offsets = np.r_[0, np.cumsum(sorted_lengths)]
    leftover: list[np.ndarray] = []
    for g0, g1 in zip(group_starts.tolist(), group_ends.tolist()):
        width = int(sorted_lengths[g0])
        block = buffer[offsets[g0] : offsets[g1]].reshape(g1 - g0, width)
        rest = _decode_block(block, order[g0:g1], fields, values, present)
        if rest.size:
            leftover.append(rest)
    if leftover:
        _decode_with_runtime(parts, np.concatenate(leftover), fields, message_class, what, values, present)
    return FlatColumns(values, present)


def decode_run(
    buffer: np.ndarray,
    first: int,
    stride: int,
    count: int,
    width: int,
    fields: Mapping[int, str],
    message_class: Any,
    what: str,
) -> FlatColumns:
    """Decode ``count`` serialized messages of ``width`` bytes each, evenly spaced in ``buffer``.

    Element i is ``buffer[first + i * stride : ... + width]``: the elements of a repeated field
    as they lie in their parents' bytes (``stride`` = element + its header), decoded in place,
    without a bytes object each. Otherwise as ``decode_flat``.

    Args:
        buffer: (B,) uint8 bytes holding the elements.
        first: offset of element 0.
        stride: bytes from one element to the next (at least ``width``).
        count: number of elements.
        width: byte length of every element.
        fields: as for ``decode_flat``.
        message_class: as for ``decode_flat``.
        what: as for ``decode_flat``.
    """
    values, present = _empty_columns(count, fields)
    if count == 0:
        return FlatColumns(values, present)
    if stride < width or first < 0 or first + (count - 1) * stride + width > buffer.size:
        raise ScenarioFormatError(
            f"{what}: {count} elements of {width} bytes every {stride} from {first} "
            f"do not fit in {buffer.size} bytes"
        )
    block = np.ndarray(shape=(count, width), dtype=np.uint8, buffer=buffer, offset=first, strides=(stride, 1))
    rest = _decode_block(block, np.arange(count), fields, values, present)
    if rest.size:
        parts = {row: block[row].tobytes() for row in rest.tolist()}
        _decode_with_runtime(parts, rest, fields, message_class, what, values, present)
    return FlatColumns(values, present)


def _decode_block(
    block: np.ndarray,
    rows: np.ndarray,
    fields: Mapping[int, str],
    values: dict[int, np.ndarray],
    present: dict[int, BoolArray],
) -> np.ndarray:
    """Decode the elements of ``block`` (M, width), one element per row, into rows ``rows``.

    Returns:
        The rows no layout covered (for the runtime).
    """
    for _ in range(_MAX_LAYOUTS_PER_LENGTH):
        entries = _walk(block[0].tobytes())
        chosen = _effective_entries(entries, fields) if entries is not None else None
        if entries is None or chosen is None:
            break
        header_cols, header_bytes, cont_cols, last_cols = _layout_check(entries, block[0])
        match = (block[:, header_cols] == header_bytes).all(axis=1)
        if cont_cols.size:
            match &= (block[:, cont_cols] >= 0x80).all(axis=1)
        if last_cols.size:
            match &= (block[:, last_cols] < 0x80).all(axis=1)
        if match.all():
            _extract(block, rows, chosen, fields, values, present)
            return rows[:0]
        _extract(block[match], rows[match], chosen, fields, values, present)
        block = block[~match]
        rows = rows[~match]
    return rows


def _extract(
    block: np.ndarray,
    rows: np.ndarray,
    chosen: dict[int, list[_Entry]],
    fields: Mapping[int, str],
    values: dict[int, np.ndarray],
    present: dict[int, BoolArray],
) -> None:
    """Write the fields of ``block`` (M elements of one layout) into rows ``rows`` of the columns."""
    for number, entries in chosen.items():
        kind = fields[number]
        entry = entries[-1]
        if kind in ("f8", "f4"):
            # The value bytes of every row (a strided, possibly unaligned view: no copy), read as
            # one little-endian value per row.
            size = 8 if kind == "f8" else 4
            values[number][rows] = block[:, entry.value_start : entry.value_start + size].view("<" + kind)[
                :, 0
            ]
        elif kind == "varint":
            values[number][rows] = _varint_values(block, entry.value_start, entry.value_len)
        else:
            pieces = [
                [
                    row.tobytes()
                    for row in np.ascontiguousarray(block[:, e.value_start : e.value_start + e.value_len])
                ]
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
    parts: Sequence[bytes] | Mapping[int, bytes],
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
    for row in sorted(rows.tolist()):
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
