"""Deterministic mutators: bytes (bit flips, interesting integers, splices, truncation) and text.

Every function takes a ``random.Random`` so a run is reproduced exactly by its seed.
"""
from __future__ import annotations

import random
import struct

INTERESTING_32 = (0, 1, 2, 3, 7, 8, 16, 64, 127, 128, 255, 256, 1000, 4096, 65535, 65536, 0x7FFFFFFF, 0x80000000,
                  0xFFFFFFFF, 0xFFFFFFFE, 100_000_000, 0x40000000)
INTERESTING_64 = (0, 1, 0x7FFFFFFFFFFFFFFF, 0x8000000000000000, 0xFFFFFFFFFFFFFFFF, 1 << 40, 1 << 32)
INTERESTING_8 = (0, 1, 0x7F, 0x80, 0xFF, 0x20, 0x0A, 0x5B, 0x5D, 0x2C, 0x3A)


def mutate_bytes(data: bytes, rng: random.Random, rounds: int | None = None, other: bytes | None = None) -> bytes:
    """``data`` with 1–8 random byte-level edits (or ``rounds``)."""
    buf = bytearray(data)
    for _ in range(rounds or rng.randint(1, 8)):
        if not buf:
            buf += bytes(rng.randrange(256) for _ in range(rng.randint(1, 16)))
            continue
        op = rng.randrange(10)
        i = rng.randrange(len(buf))
        if op == 0:  # bit flip
            buf[i] ^= 1 << rng.randrange(8)
        elif op == 1:  # interesting byte
            buf[i] = rng.choice(INTERESTING_8)
        elif op == 2 and len(buf) >= 4:  # interesting 32-bit little-endian integer
            i = rng.randrange(len(buf) - 3)
            buf[i:i + 4] = struct.pack("<I", rng.choice(INTERESTING_32))
        elif op == 3 and len(buf) >= 8:  # interesting 64-bit integer
            i = rng.randrange(len(buf) - 7)
            buf[i:i + 8] = struct.pack("<Q", rng.choice(INTERESTING_64))
        elif op == 4:  # delete a range
            del buf[i:i + rng.randint(1, 64)]
        elif op == 5:  # insert random bytes
            buf[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 32)))
        elif op == 6:  # duplicate a range
            j = min(len(buf), i + rng.randint(1, 256))
            buf[i:i] = buf[i:j]
        elif op == 7:  # truncate
            del buf[rng.randrange(len(buf)):]
        elif op == 8 and other:  # splice in a piece of another seed
            j = rng.randrange(len(other))
            buf[i:i + rng.randint(0, 64)] = other[j:j + rng.randint(1, 256)]
        else:  # add or subtract a small number to a byte
            buf[i] = (buf[i] + rng.choice((-1, 1, -16, 16, 128))) % 256
    return bytes(buf)


HOSTILE_TOKENS = ("1e999", "-1e999", "nan", "inf", "1e308", "-0", "0x10", "9" * 400, " " * 3000, "[", "]", ",",
                  "=", "*", "+", ".", "#", "\x00", "\udcff", "é", "\t", "\r", "\n", "[[[[", "a" * 2000, "1e-400",
                  "&a", "*a", "<<: *a", "!!python/object:os.system", "{", "}", "'", '"', "\\", "- ", ": ", "---")


def mutate_text(text: str, rng: random.Random, rounds: int | None = None) -> str:
    """``text`` with 1–6 token- and line-level edits (numbers → hostile numbers, lines repeated …)."""
    lines = text.split("\n")
    for _ in range(rounds or rng.randint(1, 6)):
        if not lines:
            lines = [""]
        op = rng.randrange(8)
        i = rng.randrange(len(lines))
        if op == 0:  # duplicate a line many times
            lines[i:i] = [lines[i]] * rng.choice((1, 2, 10, 200))
        elif op == 1:
            del lines[i]
        elif op == 2:  # swap two lines
            j = rng.randrange(len(lines))
            lines[i], lines[j] = lines[j], lines[i]
        elif op in (3, 4):  # replace a token with a hostile one
            toks = lines[i].split(" ")
            k = rng.randrange(len(toks))
            toks[k] = rng.choice(HOSTILE_TOKENS) if op == 3 else toks[rng.randrange(len(toks))]
            lines[i] = " ".join(toks)
        elif op == 5:  # insert a hostile token at a random character
            s = lines[i]
            k = rng.randint(0, len(s))
            lines[i] = s[:k] + rng.choice(HOSTILE_TOKENS) + s[k:]
        elif op == 6:  # truncate a line
            lines[i] = lines[i][:rng.randint(0, len(lines[i]))]
        else:  # copy a line from elsewhere
            lines.insert(i, lines[rng.randrange(len(lines))])
    return "\n".join(lines)
