"""Latency histograms in the launcher's format: the counts of an HDR histogram with the
built-in processes' parameters (1 ns .. 60 s, 3 significant digits), serialised as its V2
encoding in hex, so the launcher merges an outside seat's samples exactly like a built-in
vehicle's. Recording is O(1) and allocation-free after the first sample."""

from __future__ import annotations

import struct

#: The parameters of the built-in processes' histograms (`LatencyRecorder`).
LOWEST_NS = 1
HIGHEST_NS = 60_000_000_000
SIGNIFICANT_DIGITS = 3
#: HDR's V2 (uncompressed) cookie.
_V2_COOKIE = 0x1C849303 | 0x10

# Layout of an HDR histogram with those parameters (unit magnitude 0).
_SUB_BUCKET_COUNT_MAGNITUDE = (2 * 10**SIGNIFICANT_DIGITS - 1).bit_length()  # 11
_SUB_BUCKET_HALF_COUNT_MAGNITUDE = _SUB_BUCKET_COUNT_MAGNITUDE - 1
_SUB_BUCKET_COUNT = 1 << _SUB_BUCKET_COUNT_MAGNITUDE
_SUB_BUCKET_HALF_COUNT = _SUB_BUCKET_COUNT // 2
_SUB_BUCKET_MASK = _SUB_BUCKET_COUNT - 1


def _bucket_count() -> int:
    smallest_untrackable, buckets = _SUB_BUCKET_COUNT, 1
    while smallest_untrackable <= HIGHEST_NS:
        smallest_untrackable <<= 1
        buckets += 1
    return buckets


_COUNTS_LEN = (_bucket_count() + 1) * _SUB_BUCKET_HALF_COUNT


def _index(value: int) -> int:
    """HDR's counts index of `value` (>= 1)."""
    bucket = (value | _SUB_BUCKET_MASK).bit_length() - _SUB_BUCKET_COUNT_MAGNITUDE
    sub_bucket = value >> bucket
    return ((bucket + 1) << _SUB_BUCKET_HALF_COUNT_MAGNITUDE) + sub_bucket - _SUB_BUCKET_HALF_COUNT


def _varint(n: int, out: bytearray) -> None:
    """HDR's LEB128 (at most 9 bytes; the ninth carries 8 bits)."""
    for _ in range(8):
        if n < 0x80:
            out.append(n)
            return
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n & 0xFF)


class LatencyHistogram:
    """Counts of one latency path, in nanoseconds."""

    def __init__(self) -> None:
        self.counts = [0] * _COUNTS_LEN
        self.samples = 0
        self.max_index = -1

    def record_ns(self, ns: int) -> None:
        """One sample, clamped into 1 ns .. 60 s as the built-in recorder does."""
        i = _index(min(max(int(ns), LOWEST_NS), HIGHEST_NS))
        self.counts[i] += 1
        self.samples += 1
        if i > self.max_index:
            self.max_index = i

    def to_hex(self) -> str:
        """The V2 encoding in hex (counts up to the largest recorded, zero runs folded)."""
        body = bytearray()
        i = 0
        while i <= self.max_index:
            c = self.counts[i]
            i += 1
            if c == 0:
                zeros = 1
                while i <= self.max_index and self.counts[i] == 0:
                    zeros += 1
                    i += 1
                c = -zeros if zeros > 1 else 0
            _varint((c << 1) ^ (c >> 63), body)
        head = struct.pack(
            ">IIIIQQd",
            _V2_COOKIE,
            len(body),
            0,
            SIGNIFICANT_DIGITS,
            LOWEST_NS,
            HIGHEST_NS,
            1.0,
        )
        return (head + bytes(body)).hex()
