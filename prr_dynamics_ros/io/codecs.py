"""
The CDR layouts of the package's messages, described once; every codec derives from them.

sensor_msgs/msg/JointState and std_msgs/msg/Float64MultiArray are described
here as plain data (:data:`JOINT_STATE`, :data:`FLOAT64_MULTI_ARRAY`): their
fields in order, and which fields *vary* from one message to the next (the
stamp, the float64 arrays) while the rest (frame_id, joint names, array
lengths, the matrix layout) stays fixed over a stream.  The CDR rules (plain
CDR as ROS 2 sends it: a 4-byte encapsulation header, then every primitive
aligned to its size counted from the end of that header, strings and
sequences prefixed with a uint32 length) are written once, in :class:`_Walk`.

One walk over a description, either reading the bytes of a message
(:func:`parse`) or from the fixed values (:func:`lay_out`), gives a
:class:`Layout`: the size of the message, where each varying field (a
*slot*) lies, and its fixed bytes.  From a layout derive

* the per-message codecs of the live node, :mod:`struct` based
  (:meth:`Layout.match` unpacks a message of the layout, :class:`Packer`
  packs one), and
* the block codecs of the offline tools, over many messages of one layout at
  once with numpy (:meth:`Layout.view` reads a (K, size) byte block as a
  structured array, :meth:`Layout.fixed_bytes` finds the messages of a block
  that share the layout, :meth:`Layout.encode` fills K messages in).

Slots are named by their field path: ``header.stamp.sec``,
``header.stamp.nanosec``, ``position``, ``velocity``, ``effort``; ``data``.
Padding is zero in what is encoded here and ignored in what is read (ROS 2
serialisers leave it uninitialised).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from functools import cached_property
from operator import itemgetter
from typing import Any, Mapping, Sequence, Union

import numpy as np

from ..schema import BOOL_TYPE, JOINT_STATE_TYPE, MASS_MATRIX_TYPE, WRENCH_STAMPED_TYPE

# ------------------------------------------------------------------ descriptions


@dataclass(frozen=True)
class Primitive:
    """A fixed-size number: its :mod:`struct` code and size in bytes (= its CDR alignment)."""

    code: str
    size: int


@dataclass(frozen=True)
class Text:
    """A CDR string: uint32 length (NUL included), UTF-8 bytes, NUL."""


@dataclass(frozen=True)
class Seq:
    """A CDR sequence: uint32 count, then the elements, each aligned."""

    element: Union[Primitive, Text, 'Struct']


@dataclass(frozen=True)
class Field:
    """
    One field of a message.

    ``varies``: the field changes from message to message of a stream (a
    slot); only primitives and sequences of primitives can vary (a
    sequence's count stays fixed).
    """

    name: str
    type: Union[Primitive, Text, Seq, 'Struct']
    varies: bool = False


@dataclass(frozen=True)
class Struct:
    """A message type: its ROS name and fields in order."""

    name: str
    fields: tuple[Field, ...]


UINT8 = Primitive('B', 1)
INT32 = Primitive('i', 4)
UINT32 = Primitive('I', 4)
FLOAT64 = Primitive('d', 8)
STRING = Text()

TIME = Struct('builtin_interfaces/msg/Time', (
    Field('sec', INT32, varies=True), Field('nanosec', UINT32, varies=True)))
HEADER = Struct('std_msgs/msg/Header', (Field('stamp', TIME), Field('frame_id', STRING)))
JOINT_STATE = Struct(JOINT_STATE_TYPE, (
    Field('header', HEADER), Field('name', Seq(STRING)),
    Field('position', Seq(FLOAT64), varies=True), Field('velocity', Seq(FLOAT64), varies=True),
    Field('effort', Seq(FLOAT64), varies=True)))
MULTI_ARRAY_DIMENSION = Struct('std_msgs/msg/MultiArrayDimension', (
    Field('label', STRING), Field('size', UINT32), Field('stride', UINT32)))
MULTI_ARRAY_LAYOUT = Struct('std_msgs/msg/MultiArrayLayout', (
    Field('dim', Seq(MULTI_ARRAY_DIMENSION)), Field('data_offset', UINT32)))
FLOAT64_MULTI_ARRAY = Struct(MASS_MATRIX_TYPE, (
    Field('layout', MULTI_ARRAY_LAYOUT), Field('data', Seq(FLOAT64), varies=True)))
VECTOR3 = Struct('geometry_msgs/msg/Vector3', tuple(
    Field(axis, FLOAT64, varies=True) for axis in 'xyz'))
WRENCH = Struct('geometry_msgs/msg/Wrench', (Field('force', VECTOR3), Field('torque', VECTOR3)))
WRENCH_STAMPED = Struct(WRENCH_STAMPED_TYPE, (Field('header', HEADER), Field('wrench', WRENCH)))
#: std_msgs/msg/Bool (``data``: 0 or 1; the collision flag).
BOOL = Struct(BOOL_TYPE, (Field('data', UINT8, varies=True),))
#: The six slots of a wrench, in order [f; μ].
WRENCH_SLOTS = tuple(f'wrench.{part}.{axis}' for part in ('force', 'torque') for axis in 'xyz')

#: Encapsulation headers of plain CDR, by byte order (what rmw_fastrtps sends: little).
ENCAPSULATION = {True: b'\x00\x01\x00\x00', False: b'\x00\x00\x00\x00'}
_BODY = 4   # alignment counts from the end of the encapsulation header

# ------------------------------------------------------------------------ layouts


@dataclass(frozen=True)
class Slot:
    """Where a varying field lies: byte offset, :mod:`struct` code, element count (1: scalar)."""

    offset: int
    code: str
    count: int
    scalar: bool


@dataclass(frozen=True)
class Layout:
    """
    One byte layout of a message type: its fixed bytes and where its slots are.

    ``pieces`` cover the message in order: ``('fixed', offset, bytes)``,
    ``('pad', offset, length)`` or ``('slot', offset, path)``.  ``fixed``
    holds the fixed field values by path (strings, string tuples, numbers,
    tuples of dicts for sequences of structs).
    """

    message: Struct
    little: bool
    size: int
    pieces: tuple[tuple[str, int, Any], ...]
    slots: Mapping[str, Slot]
    fixed: Mapping[str, Any]

    @property
    def endian(self) -> str:
        """Return the :mod:`struct`/numpy byte-order character."""
        return '<' if self.little else '>'

    def _format(self, item: tuple[str, int, Any]) -> str:
        kind, _, value = item
        if kind == 'slot':
            slot = self.slots[value]
            return f'{slot.count}{slot.code}'
        return f'{value if kind == "pad" else len(value)}{"x" if kind == "pad" else "s"}'

    # -- per message ------------------------------------------------------------

    @cached_property
    def _unpacker(self) -> tuple[struct.Struct, Any, tuple, dict[str, int | slice]]:
        """Struct of the whole message, getter of its fixed items, their values, slot items."""
        fmt, fixed_items, fixed_values, where, index = [self.endian], [], [], {}, 0
        for item in self.pieces:
            fmt.append(self._format(item))
            kind, _, value = item
            if kind == 'fixed':
                fixed_items.append(index)
                fixed_values.append(value)
                index += 1
            elif kind == 'slot':
                slot = self.slots[value]
                where[value] = index if slot.scalar else slice(index, index + slot.count)
                index += slot.count
        getter = (itemgetter(*fixed_items) if len(fixed_items) > 1
                  else lambda v, i=fixed_items[0]: (v[i],))
        return struct.Struct(''.join(fmt)), getter, tuple(fixed_values), where

    def match(self, data: bytes) -> tuple | None:
        """
        Unpack a message of this layout, or ``None`` if ``data`` does not have it.

        Returns the flat tuple of every item; :meth:`item` says where a slot's
        values are in it.  Bytes past :attr:`size` are ignored.
        """
        unpacker, getter, expected, _ = self._unpacker
        if len(data) < self.size:
            return None
        values = unpacker.unpack_from(data)
        return values if getter(values) == expected else None

    def item(self, path: str) -> int | slice:
        """Return the index (scalar) or slice (sequence) of slot ``path`` in :meth:`match`."""
        return self._unpacker[3][path]

    def packer(self) -> Packer:
        """Return the per-message encoder of this layout (little-endian layouts only)."""
        return Packer(self)

    # -- blocks -----------------------------------------------------------------

    def dtype(self, itemsize: int | None = None) -> np.dtype:
        """Return the numpy structured dtype of the slots, over rows of ``itemsize`` bytes."""
        dtypes = {'B': 'u1', 'i': 'i4', 'I': 'u4', 'd': 'f8'}
        names = list(self.slots)
        formats = [self.endian + dtypes[s.code] if s.scalar else
                   (self.endian + dtypes[s.code], (s.count,)) for s in self.slots.values()]
        return np.dtype({'names': names, 'formats': formats,
                         'offsets': [s.offset for s in self.slots.values()],
                         'itemsize': itemsize or self.size})

    def view(self, block: np.ndarray) -> np.ndarray:
        """Read a C-contiguous (K, L ≥ size) uint8 block of messages as a (K,) structured array."""
        return block.view(self.dtype(block.shape[1]))[:, 0]

    @cached_property
    def template(self) -> np.ndarray:
        """Return the bytes of a message of this layout with zero slots and padding."""
        out = np.zeros(self.size, np.uint8)
        for kind, offset, value in self.pieces:
            if kind == 'fixed':
                out[offset:offset + len(value)] = np.frombuffer(value, np.uint8)
        return out

    @cached_property
    def fixed_bytes(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the indices of the fixed bytes (not slots, not padding) and their values."""
        index = np.concatenate([np.arange(offset, offset + len(value)) for kind, offset, value
                                in self.pieces if kind == 'fixed'])
        return index, self.template[index]

    def encode(self, count: int, values: Mapping[str, Any]) -> np.ndarray:
        """Return ``count`` messages as a (count, size) uint8 array; ``values`` by slot path."""
        out = np.empty((count, self.size), np.uint8)
        out[:] = self.template
        view = self.view(out)
        for path, value in values.items():
            view[path] = value
        return out


class Packer:
    """
    Pack single messages of one layout with :mod:`struct`.

    :meth:`pack` takes every slot value in order (a number, or a sequence of
    ``count`` numbers); :meth:`head` packs all but the last slot, and
    :attr:`tail` (a ``struct.Struct``) the last one, so that messages
    differing only in their last slot share one head.
    """

    def __init__(self, layout: Layout) -> None:
        if not layout.little or layout.pieces[-1][0] != 'slot':
            raise ValueError('packing needs a little-endian layout that ends with a slot')
        merged: list[list] = []   # [fixed bytes before the slot, slot path] pairs
        pending = b''
        for kind, _, value in layout.pieces:
            if kind == 'slot':
                merged.append([pending, value])
                pending = b''
            else:
                pending += value if kind == 'fixed' else bytes(value)
        slots = [layout.slots[path] for _, path in merged]
        self._plan = [(fixed, slot.scalar) for (fixed, _), slot in zip(merged, slots)]
        head = ''.join(f'{len(fixed)}s{slot.count}{slot.code}'
                       for (fixed, _), slot in zip(merged[:-1], slots))
        self._head = struct.Struct(f'<{head}{len(merged[-1][0])}s')
        self.tail = struct.Struct(f'<{slots[-1].count}{slots[-1].code}')

    def head(self, *values: Any) -> bytes:
        """Pack everything before the last slot, from the values of the other slots."""
        args: list = []
        for (fixed, scalar), value in zip(self._plan, values):
            args.append(fixed)
            if scalar:
                args.append(value)
            else:
                args.extend(value)
        args.append(self._plan[-1][0])
        return self._head.pack(*args)

    def pack(self, *values: Any) -> bytes:
        """Pack one message from every slot value, in order."""
        last = values[-1]
        return self.head(*values[:-1]) + (self.tail.pack(last) if self._plan[-1][1]
                                          else self.tail.pack(*last))


class _Walk:
    """
    The CDR rules, once: walk a message description, reading bytes or writing values.

    With ``data`` the fixed values are read from it (ValueError if it is not
    such a message); without, they come from ``values`` (nested dicts by
    field name; a varying sequence gives its count or any sized value).
    """

    def __init__(self, message: Struct, data: bytes | None, values: Mapping | None) -> None:
        if data is not None:
            if len(data) < _BODY or data[0] != 0 or data[1] not in (0, 1):
                raise ValueError('not plain CDR (encapsulation '
                                 f'{bytes(data[:2]).hex() or "missing"})')
            self.little = data[1] == 1
            header = bytes(data[:_BODY])
        else:
            self.little = True
            header = ENCAPSULATION[True]
        self.data = data
        self.offset = _BODY
        self.pieces: list[tuple[str, int, Any]] = [('fixed', 0, header)]
        self.slots: dict[str, Slot] = {}
        self.fixed: dict[str, Any] = {}
        self._struct(message, values, '', True)
        self.layout = Layout(message, self.little, self.offset, tuple(self.pieces),
                             self.slots, self.fixed)

    def _align(self, size: int) -> None:
        pad = -(self.offset - _BODY) % size
        if pad:
            self.pieces.append(('pad', self.offset, pad))
            self.offset += pad

    def _fixed(self, raw: bytes) -> None:
        kind, offset, previous = self.pieces[-1]
        if kind == 'fixed' and offset + len(previous) == self.offset:
            self.pieces[-1] = (kind, offset, previous + raw)
        else:
            self.pieces.append(('fixed', self.offset, raw))

    def _take(self, size: int) -> bytes:
        if self.data is not None and self.offset + size > len(self.data):
            raise ValueError(f'message ends at byte {len(self.data)}, before a field at '
                             f'{self.offset}')
        return bytes(self.data[self.offset:self.offset + size]) if self.data is not None else b''

    def _number(self, kind: Primitive, value: Any) -> int | float:
        self._align(kind.size)
        fmt = ('<' if self.little else '>') + kind.code
        raw = self._take(kind.size)
        if self.data is None:
            raw = struct.pack(fmt, value)
        else:
            value, = struct.unpack(fmt, raw)
        self._fixed(raw)
        self.offset += kind.size
        return value

    def _string(self, value: str | None) -> str:
        encoded = None if value is None else value.encode() + b'\0'
        length = self._number(UINT32, None if encoded is None else len(encoded))
        if self.data is not None:
            encoded = self._take(length)
            if not length or encoded[-1] != 0:
                raise ValueError(f'string at byte {self.offset} is not NUL-terminated')
            value = encoded[:-1].decode()
        self._fixed(encoded)
        self.offset += length
        return value

    def _count(self, value: Any) -> int:
        count = self._number(UINT32, None if value is None else
                             value if isinstance(value, int) else len(value))
        if self.data is not None and count > len(self.data):
            raise ValueError(f'sequence of {count} elements in {len(self.data)} bytes')
        return count

    def _struct(self, message: Struct, values: Mapping | None, prefix: str, top: bool
                ) -> dict[str, Any]:
        """Walk the fields of ``message``; ``top``: not inside a sequence (slots allowed)."""
        out = {}
        for item in message.fields:
            path = prefix + item.name
            value = None if values is None else values.get(item.name)
            kind = item.type
            if item.varies:
                if not top:
                    raise ValueError(f'{path}: a field in a sequence cannot vary')
                element = kind.element if isinstance(kind, Seq) else kind
                count = self._count(value) if isinstance(kind, Seq) else 1
                if count:
                    self._align(element.size)
                self._take(element.size * count)
                self.slots[path] = Slot(self.offset, element.code, count,
                                        not isinstance(kind, Seq))
                self.pieces.append(('slot', self.offset, path))
                self.offset += element.size * count
                continue
            if isinstance(kind, Struct):
                out[item.name] = self._struct(kind, value, path + '.', top)
                continue
            if isinstance(kind, Seq):
                count = self._count(value)
                out[item.name] = tuple(self._single(kind.element, None if value is None
                                                    else value[k], path)
                                       for k in range(count))
            else:
                out[item.name] = self._single(kind, value, path)
            if top:
                self.fixed[path] = out[item.name]
        return out

    def _single(self, kind: Primitive | Text | Struct, value: Any, path: str) -> Any:
        if isinstance(kind, Text):
            return self._string(value)
        if isinstance(kind, Primitive):
            return self._number(kind, value)
        return self._struct(kind, value, path + '.', False)


def parse(message: Struct, data: bytes) -> Layout:
    """Return the layout of serialised ``data`` (plain CDR); ValueError if it is not one."""
    try:
        return _Walk(message, data, None).layout
    except (UnicodeDecodeError, struct.error) as error:
        raise ValueError(f'not a serialised {message.name}: {error}') from None


def lay_out(message: Struct, values: Mapping[str, Any]) -> Layout:
    """Return the little-endian layout of ``message`` with the fixed ``values`` (nested dicts)."""
    return _Walk(message, None, values).layout


def joint_state_layout(frame_id: str, names: Sequence[str], position: int, velocity: int,
                       effort: int) -> Layout:
    """Return the layout of a JointState: ``frame_id``, joint ``names`` and array lengths."""
    return lay_out(JOINT_STATE, {'header': {'frame_id': frame_id}, 'name': list(names),
                                 'position': position, 'velocity': velocity, 'effort': effort})


def wrench_layout(frame_id: str) -> Layout:
    """Return the layout of a WrenchStamped with ``frame_id``."""
    return lay_out(WRENCH_STAMPED, {'header': {'frame_id': frame_id}})


def bool_layout() -> Layout:
    """Return the layout of a std_msgs/Bool."""
    return lay_out(BOOL, {})


def matrix_layout(n: int, dims: Sequence[str]) -> Layout:
    """Return the layout of an n×n row-major Float64MultiArray with dimension labels ``dims``."""
    rows, cols = dims
    return lay_out(FLOAT64_MULTI_ARRAY, {'layout': {
        'dim': [{'label': rows, 'size': n, 'stride': n * n},
                {'label': cols, 'size': n, 'stride': n}], 'data_offset': 0},
        'data': n * n})


@dataclass
class LayoutCache:
    """The layouts of recently seen messages, by message length (at most ``limit``)."""

    message: Struct
    limit: int = 32
    _layouts: dict[int, Layout] = field(default_factory=dict)

    def layout(self, data: bytes) -> tuple[Layout, tuple]:
        """Return the layout of ``data`` and its unpacked items; ValueError if not a message."""
        layout = self._layouts.get(len(data))
        values = layout.match(data) if layout is not None else None
        if values is None:
            layout = parse(self.message, data)
            values = layout.match(data)
            if len(self._layouts) >= self.limit:
                self._layouts.clear()
            self._layouts[len(data)] = layout
        return layout, values
