"""The emulator's shared-memory packets as ctypes structures (src/ipc/packets.rs).

Same byte layouts as the Rust `#[repr(C)]` structs (native-endian, alignment 8, explicit
zero `_pad` fields) and the same iceoryx2 type names: the binding takes a payload's type
name from a `type_name()` static method when the class has one (iceoryx2/type_name.py),
which is how these classes pin `platoon_emu::<Name>.v1`. A service opened with another name
or size is refused by iceoryx2 (`IncompatibleTypes`).
"""

from __future__ import annotations

import ctypes
from typing import TypeVar

#: The version suffix of every type name: a layout change bumps it.
TYPE_VERSION = "v1"


class SensorSample(ctypes.Structure):
    """Plant -> vehicle i: one measurement sample, 80 bytes."""

    _fields_ = [
        ("step", ctypes.c_uint64),
        ("sim_time", ctypes.c_double),
        ("sent_ns", ctypes.c_uint64),
        ("vehicle", ctypes.c_uint32),
        ("radar_valid", ctypes.c_uint32),
        ("y", ctypes.c_double * 3),
        ("y_len", ctypes.c_uint32),
        ("_pad", ctypes.c_uint32),
        ("radar", ctypes.c_double * 2),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name of the Rust struct."""
        return f"platoon_emu::SensorSample.{TYPE_VERSION}"


class Command(ctypes.Structure):
    """Vehicle i -> plant: the command answering one sample, 40 bytes."""

    _fields_ = [
        ("vehicle", ctypes.c_uint32),
        ("degraded", ctypes.c_uint32),
        ("step", ctypes.c_uint64),
        ("u", ctypes.c_double),
        ("sample_sent_ns", ctypes.c_uint64),
        ("sent_ns", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name of the Rust struct."""
        return f"platoon_emu::Command.{TYPE_VERSION}"


class V2vPacket(ctypes.Structure):
    """V2V broadcast (sender -> gate -> receivers), 56 bytes."""

    _fields_ = [
        ("sender", ctypes.c_uint32),
        ("_pad", ctypes.c_uint32),
        ("step", ctypes.c_uint64),
        ("state", ctypes.c_double * 3),
        ("u", ctypes.c_double),
        ("sent_ns", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name of the Rust struct."""
        return f"platoon_emu::V2vPacket.{TYPE_VERSION}"


class Control(ctypes.Structure):
    """Launcher <-> processes control message, 24 bytes."""

    _fields_ = [
        ("kind", ctypes.c_uint32),
        ("process", ctypes.c_uint32),
        ("step", ctypes.c_uint64),
        ("sent_ns", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name of the Rust struct."""
        return f"platoon_emu::Control.{TYPE_VERSION}"


#: Sizes and offsets of src/ipc/packets.rs, checked at import (as Rust checks them at
#: compile time): a wrong layout here would be accepted by iceoryx2 only if the size
#: matched, and then read garbage.
_LAYOUT: dict[type[ctypes.Structure], tuple[int, dict[str, int]]] = {
    SensorSample: (
        80,
        {
            "step": 0,
            "sim_time": 8,
            "sent_ns": 16,
            "vehicle": 24,
            "radar_valid": 28,
            "y": 32,
            "y_len": 56,
            "radar": 64,
        },
    ),
    Command: (
        40,
        {"vehicle": 0, "degraded": 4, "step": 8, "u": 16, "sample_sent_ns": 24, "sent_ns": 32},
    ),
    V2vPacket: (56, {"sender": 0, "step": 8, "state": 16, "u": 40, "sent_ns": 48}),
    Control: (24, {"kind": 0, "process": 4, "step": 8, "sent_ns": 16}),
}

for _cls, (_size, _offsets) in _LAYOUT.items():
    if ctypes.sizeof(_cls) != _size or ctypes.alignment(_cls) != 8:
        raise ImportError(f"{_cls.__name__}: size {ctypes.sizeof(_cls)}, expected {_size}")
    for _field, _offset in _offsets.items():
        if getattr(_cls, _field).offset != _offset:
            raise ImportError(f"{_cls.__name__}.{_field}: offset differs from the Rust struct")


S = TypeVar("S", bound=ctypes.Structure)


def copy_payload(cls: type[S], ptr: int) -> S:
    """A copy of the `cls` at address `ptr` (a received sample's payload), so the sample
    can be released at once."""
    value = cls()
    ctypes.memmove(ctypes.byref(value), ptr, ctypes.sizeof(cls))
    return value
