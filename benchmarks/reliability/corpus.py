"""Hostile scan files: well-formed seeds and the ways real files go wrong.

The property tests, the fuzzer and the upload fuzzing all draw from here, so
a new way of breaking a file is added once and exercised everywhere. Every
mutation is a pure function of the input bytes and a ``random.Random``, so a
failure reproduces from its seed.
"""

from __future__ import annotations

import io
import random
import re
from collections.abc import Callable

import numpy as np

from harness.scans import las_bytes

Mutation = Callable[[bytes, random.Random], bytes]


def _cube(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-1, 1, (n, 3))
    face = rng.integers(0, 6, n)
    pts[np.arange(n), face // 2] = np.where(face % 2 == 0, -1.0, 1.0)
    return pts


def _ply(
    points: np.ndarray,
    *,
    fmt: str = "binary_little_endian",
    normals: bool = False,
    faces: int = 0,
    dtype: str = "float",
) -> bytes:
    n = len(points)
    props = "".join(f"property {dtype} {c}\n" for c in "xyz")
    if normals:
        props += "".join(f"property float {c}\n" for c in ("nx", "ny", "nz"))
    header = f"ply\nformat {fmt} 1.0\ncomment hostile-input seed\nelement vertex {n}\n{props}"
    if faces:
        header += f"element face {faces}\nproperty list uchar int vertex_indices\n"
    header += "end_header\n"
    cols = [points]
    if normals:
        cols.append(points / np.linalg.norm(points, axis=1, keepdims=True))
    table = np.hstack(cols)
    if fmt == "ascii":
        body = io.BytesIO()
        np.savetxt(body, table, fmt="%.6g")
        body.write(b"".join(b"3 0 1 2\n" for _ in range(faces)))
        return header.encode() + body.getvalue()
    order = "<" if fmt == "binary_little_endian" else ">"
    code = {"float": "f4", "double": "f8"}[dtype]
    vert = table[:, :3].astype(order + code)
    rows = vert if not normals else None
    if normals:
        rec = np.empty(n, dtype=[(c, order + code) for c in "xyz"] + [(c, order + "f4") for c in ("nx", "ny", "nz")])
        for i, c in enumerate(("x", "y", "z", "nx", "ny", "nz")):
            rec[c] = table[:, i]
        rows = rec
    face = (b"\x03" + np.array([0, 1, 2], order + "i4").tobytes()) * faces
    return header.encode() + rows.tobytes() + face


def _xyz(points: np.ndarray, *, header: str | None = None, sep: str = " ", normals: bool = False) -> bytes:
    table = np.hstack([points, points / np.linalg.norm(points, axis=1, keepdims=True)]) if normals else points
    body = io.StringIO()
    if header:
        body.write(header + "\n")
    np.savetxt(body, table, fmt="%.6g", delimiter=sep)
    return body.getvalue().encode()


def _e57(points: np.ndarray) -> bytes:
    """Two scans, the second turned 90 degrees about z and moved: pye57 writes to a path only."""
    import tempfile
    from pathlib import Path

    import pye57

    half = len(points) // 2
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "seed.e57"
        e57 = pye57.E57(str(path), mode="w")
        for part, rotation, translation in (
            (points[:half], [1.0, 0.0, 0.0, 0.0], [10.0, 0.0, 0.0]),
            (points[half:], [np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)], [0.0, 0.0, 5.0]),
        ):
            columns = {f"cartesian{c}": np.ascontiguousarray(part[:, i]) for i, c in enumerate("XYZ")}
            e57.write_scan_raw(columns, rotation=np.array(rotation), translation=np.array(translation))
        e57.close()
        return path.read_bytes()


def _obj(points: np.ndarray) -> bytes:
    rows = "".join(f"v {x:.6g} {y:.6g} {z:.6g}\n" for x, y, z in points)
    return ("# hostile-input seed\no cube\n" + rows + "vn 0 0 1\nf 1 2 3\nf 2 3 4\n").encode()


def _off(points: np.ndarray) -> bytes:
    rows = "".join(f"{x:.6g} {y:.6g} {z:.6g}\n" for x, y, z in points)
    return (f"OFF\n# hostile-input seed\n{len(points)} 2 0\n" + rows + "3 0 1 2\n3 1 2 3\n").encode()


def seeds(n: int = 150) -> dict[str, bytes]:
    """Valid files of every layout the readers accept, named with their extension."""
    pts = _cube(n)
    return {
        "binary.ply": _ply(pts),
        "binary_be_double.ply": _ply(pts, fmt="binary_big_endian", dtype="double"),
        "normals.ply": _ply(pts, normals=True),
        "mesh.ply": _ply(pts, faces=20),
        "ascii.ply": _ply(pts, fmt="ascii"),
        "ascii_mesh.ply": _ply(pts, fmt="ascii", faces=5),
        "plain.xyz": _xyz(pts),
        "header.csv": _xyz(pts, header="x,y,z", sep=","),
        "normals.txt": _xyz(pts, normals=True, sep="\t"),
        "semicolon.pts": _xyz(pts, header="# scanner export", sep=";"),
        "lidar.las": las_bytes(pts),
        "lidar.laz": las_bytes(pts, compressed=True),
        "two_scans.e57": _e57(pts),
        "mesh.obj": _obj(pts),
        "mesh.off": _off(pts),
    }


# -- mutations ------------------------------------------------------------------

HUGE_COUNTS = [10**12, 10**9, 2**31, 2**32 + 3, 2**63, 10**30, -1, -(10**12), 0]
BAD_TYPES = ["list uchar float", "list uint int", "char", "uchar", "int64", "string", "float128", "list"]
BAD_TOKENS = [b"nan", b"NaN", b"inf", b"-inf", b"1e400", b"-1e400", b"0x1p3", b"1,5", b"--1", b"\xff\xfe", b""]


def truncate(data: bytes, rng: random.Random) -> bytes:
    return data[: rng.randrange(len(data) + 1)]


def flip_bytes(data: bytes, rng: random.Random) -> bytes:
    buf = bytearray(data)
    for _ in range(rng.randint(1, 16)):
        if buf:
            buf[rng.randrange(len(buf))] = rng.randrange(256)
    return bytes(buf)


def insert_garbage(data: bytes, rng: random.Random) -> bytes:
    at = rng.randrange(len(data) + 1)
    return data[:at] + rng.randbytes(rng.randint(1, 512)) + data[at:]


def delete_span(data: bytes, rng: random.Random) -> bytes:
    if not data:
        return data
    at = rng.randrange(len(data))
    return data[:at] + data[at + rng.randint(1, 256) :]


def duplicate_span(data: bytes, rng: random.Random) -> bytes:
    if not data:
        return data
    at = rng.randrange(len(data))
    span = data[at : at + rng.randint(1, 256)]
    return data[:at] + span * rng.randint(2, 50) + data[at:]


def huge_count(data: bytes, rng: random.Random) -> bytes:
    """Change an ``element NAME COUNT`` line's count (PLY) or add a count line (XYZ)."""
    value = str(rng.choice(HUGE_COUNTS)).encode()
    lines = list(re.finditer(rb"element (\S+) (\S+)", data[:4096]))
    if not lines:
        return value + b"\n" + data
    m = rng.choice(lines)
    return data[: m.start(2)] + value + data[m.end(2) :]


def wrong_type(data: bytes, rng: random.Random) -> bytes:
    props = list(re.finditer(rb"property (\S+(?: \S+ \S+)?) (\w+)\n", data[:4096]))
    if not props:
        return flip_bytes(data, rng)
    m = rng.choice(props)
    return data[: m.start(1)] + rng.choice(BAD_TYPES).encode() + data[m.end(1) :]


def bad_token(data: bytes, rng: random.Random) -> bytes:
    """Replace one number of a text body with NaN, inf, an overflow or junk."""
    numbers = list(re.finditer(rb"-?\d+\.?\d*(?:e-?\d+)?", data))
    if not numbers:
        return data + b"\n" + rng.choice(BAD_TOKENS)
    m = rng.choice(numbers)
    return data[: m.start()] + rng.choice(BAD_TOKENS) + data[m.end() :]


def nan_binary(data: bytes, rng: random.Random) -> bytes:
    """Overwrite 4 body bytes of a binary file with a NaN or an infinity."""
    end = data.find(b"end_header\n")
    start = end + 11 if end >= 0 else 0
    if len(data) - start < 4:
        return data
    at = rng.randrange(start, len(data) - 3)
    value = np.array([rng.choice([np.nan, np.inf, -np.inf, 3e38])], "<f4").tobytes()
    return data[:at] + value + data[at + 4 :]


def long_line(data: bytes, rng: random.Random) -> bytes:
    at = rng.randrange(len(data) + 1)
    filler = rng.choice([b"1 ", b"A", b"9", b"# ", b" "]) * rng.randint(10_000, 200_000)
    return data[:at] + filler + data[at:]


def non_utf8(data: bytes, rng: random.Random) -> bytes:
    at = rng.randrange(len(data) + 1)
    return data[:at] + rng.choice([b"\xff", b"\xc3\x28", b"\x80\x80", b"\xed\xa0\x80", b"\x00"]) + data[at:]


def line_endings(data: bytes, rng: random.Random) -> bytes:
    return data.replace(b"\n", rng.choice([b"\r\n", b"\r", b"\n\n", b""]))


def garbage(data: bytes, rng: random.Random) -> bytes:
    """Replace everything after a plausible first line with random bytes."""
    first = data.split(b"\n", 1)[0]
    return first + b"\n" + rng.randbytes(rng.randint(0, 4096))


MUTATIONS: list[Mutation] = [
    truncate,
    flip_bytes,
    insert_garbage,
    delete_span,
    duplicate_span,
    huge_count,
    wrong_type,
    bad_token,
    nan_binary,
    long_line,
    non_utf8,
    line_endings,
    garbage,
]


def hostile(rng: random.Random, seed_files: dict[str, bytes] | None = None) -> tuple[str, bytes]:
    """A seed with one to three random mutations: (file name, content)."""
    files = seed_files or seeds()
    name = rng.choice(sorted(files))
    data = files[name]
    for _ in range(rng.randint(1, 3)):
        data = rng.choice(MUTATIONS)(data, rng)
    return name, data


# -- file names -----------------------------------------------------------------

HOSTILE_NAMES: list[bytes] = [
    b"../../../../tmp/escaped.ply",
    b"/etc/passwd.ply",
    b"..\\..\\windows\\evil.xyz",
    b"a/b/c/../../d.ply",
    b"./.hidden.ply",
    b"..",
    b".",
    b"",
    b"nul\x00byte.ply",
    b"\xff\xfe\xfdnot-utf8.ply",
    b"caf\xc3\xa9.xyz",
    b"line\r\nX-Injected: yes.ply",
    b'quote".ply',
    b"semi;colon=1.ply",
    b"%2e%2e%2fencoded.ply",
    b"CON.ply",
    b"x" * 5000 + b".ply",
    b"scan.ply.exe",
    b"scan.PLY",
    b"\xe2\x80\xaeylp.txt",  # right-to-left override
]


# -- raw multipart --------------------------------------------------------------


def multipart(
    fields: dict[bytes, bytes], filename: bytes | None, content: bytes, boundary: bytes = b"hostile-boundary-7d1f"
) -> tuple[bytes, str]:
    """A multipart/form-data body built byte by byte, so names need not be valid UTF-8
    (HTTP clients refuse to send what a hostile station could). Returns (body, content type)."""
    parts = [
        b"--" + boundary + b'\r\nContent-Disposition: form-data; name="' + name + b'"\r\n\r\n' + value + b"\r\n"
        for name, value in fields.items()
    ]
    if filename is not None:
        parts.append(
            b"--"
            + boundary
            + b'\r\nContent-Disposition: form-data; name="file"; filename="'
            + filename
            + b'"\r\nContent-Type: application/octet-stream\r\n\r\n'
            + content
            + b"\r\n"
        )
    body = b"".join(parts) + b"--" + boundary + b"--\r\n"
    return body, "multipart/form-data; boundary=" + boundary.decode("latin-1")


def with_extension(name: bytes, seed_name: str) -> bytes:
    """A hostile name that still ends like the seed's format (so the content gets parsed)."""
    return name + b"." + seed_name.rsplit(".", 1)[1].encode()
