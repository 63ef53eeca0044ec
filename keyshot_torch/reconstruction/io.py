"""PLY files of coloured points with normals, and of triangle meshes; written atomically.

Writer: binary little-endian (or ASCII) PLY 1.0 with the property names that MeshLab, CloudCompare and
open3d read: ``x y z`` (float), ``nx ny nz`` (float), ``red green blue`` (uchar) per vertex, and for a
mesh ``element face`` with ``property list uchar int vertex_indices``. Positions are written as float32
unless ``double=True`` (float32 keeps 0.1 mm within 1 km of the origin).

Reader: ``ascii`` and ``binary_little_endian`` / ``binary_big_endian`` files with any scalar vertex
properties and a face list property; missing normals come back as None (meshes) or zeros (clouds),
missing colours as gray 128. Malformed files raise :class:`FormatError` naming the file and, for the
header, the line.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import FormatError, InputError
from ..files import write_atomic
from .dense import PointCloud
from .surface import TriangleMesh

PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
             "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
             "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


def _vertex_table(positions_xyz, normals_xyz, colors_rgb, double: bool) -> np.ndarray:
    real = "<f8" if double else "<f4"
    fields = [("x", real), ("y", real), ("z", real)]
    if normals_xyz is not None:
        fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    table = np.empty(len(positions_xyz), dtype=fields)
    for k, axis in enumerate("xyz"):
        table[axis] = positions_xyz[:, k]
        if normals_xyz is not None:
            table[f"n{axis}"] = normals_xyz[:, k]
    for k, name in enumerate(("red", "green", "blue")):
        table[name] = colors_rgb[:, k]
    return table


def _header(table: np.ndarray, faces: int | None, ascii: bool) -> bytes:
    names = {"<f4": "float", "<f8": "double", "|u1": "uchar"}
    lines = ["ply", f"format {'ascii' if ascii else 'binary_little_endian'} 1.0", "comment keyshot_torch",
             f"element vertex {len(table)}"]
    lines += [f"property {names[table.dtype[name].str]} {name}" for name in table.dtype.names]
    if faces is not None:
        lines += [f"element face {faces}", "property list uchar int vertex_indices"]
    return ("\n".join(lines + ["end_header"]) + "\n").encode("ascii")


def _write_chunks(path: Path, chunks) -> None:
    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            for chunk in chunks:
                f.write(chunk)

    write_atomic(path, write)


def _rows_ascii(table: np.ndarray) -> bytes:
    columns = [table[name] for name in table.dtype.names]
    formats = ["%d" if c.dtype.kind in "iu" else "%.17g" if c.dtype.itemsize == 8 else "%.9g" for c in columns]
    lines = [" ".join(fmt % v for fmt, v in zip(formats, row)) for row in zip(*columns)]
    return ("\n".join(lines) + "\n").encode("ascii") if lines else b""


def _faces_table(triangles: np.ndarray) -> np.ndarray:
    faces = np.empty(len(triangles), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    faces["n"], faces["i"] = 3, triangles
    return faces


def write_points_ply(path: str | Path, cloud: PointCloud, ascii: bool = False, double: bool = False) -> None:
    """Write a coloured cloud with normals as PLY (atomic)."""
    table = _vertex_table(cloud.positions_xyz, cloud.normals_xyz, cloud.colors_rgb, double)
    body = _rows_ascii(table) if ascii else table.tobytes()
    _write_chunks(Path(path), [_header(table, None, ascii), body])


def write_mesh_ply(path: str | Path, mesh: TriangleMesh, ascii: bool = False, double: bool = False) -> None:
    """Write a triangle mesh with vertex colours (and normals when present) as PLY (atomic)."""
    table = _vertex_table(mesh.vertices_xyz, mesh.vertex_normals_xyz, mesh.vertex_colors_rgb, double)
    if ascii:
        faces = "".join(f"3 {a} {b} {c}\n" for a, b, c in mesh.triangles.tolist()).encode("ascii")
        body = [_rows_ascii(table), faces]
    else:
        body = [table.tobytes(), _faces_table(mesh.triangles).tobytes()]
    _write_chunks(Path(path), [_header(table, len(mesh.triangles), ascii), *body])


# --------------------------------------------------------------------------------------------------- reading

def _parse_header(path: Path, data: bytes) -> tuple[str, list, int]:
    """``(format, elements, body offset)``; elements are ``[name, count, [(prop, type or (count, item))]]``."""
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise FormatError(path, "not a PLY file (expected 'ply' first and an 'end_header' line)", 1)
    newline = data.find(b"\n", end)
    offset = len(data) if newline < 0 else newline + 1
    fmt, elements = None, []
    for number, line in enumerate(data[:end].decode("ascii", "replace").splitlines(), start=1):
        words = line.split()
        if not words or words[0] in ("ply", "comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) >= 2 and words[1] in FORMATS:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append([words[1], int(words[2]), []])
        elif words[0] == "property" and elements and len(words) == 3 and words[1] in PLY_TYPES:
            elements[-1][2].append((words[2], PLY_TYPES[words[1]]))
        elif (words[0] == "property" and elements and len(words) == 5 and words[1] == "list"
              and words[2] in PLY_TYPES and words[3] in PLY_TYPES):
            elements[-1][2].append((words[4], (PLY_TYPES[words[2]], PLY_TYPES[words[3]])))
        else:
            raise FormatError(path, f"unexpected header line {line!r}", number)
    if fmt is None:
        raise FormatError(path, "missing or unknown 'format' line (expected ascii or binary_*_endian 1.0)")
    return fmt, elements, offset


def _read_binary(path: Path, data: bytes, offset: int, elements: list, order: str) -> dict:
    out = {}
    for name, count, props in elements:
        lists = [p for p in props if isinstance(p[1], tuple)]
        if not lists:
            dtype = np.dtype([(p, order + t) for p, t in props])
            if offset + count * dtype.itemsize > len(data):
                raise FormatError(path, f"element {name}: file ends before its {count} rows")
            out[name] = np.frombuffer(data, dtype, count, offset)
            offset += count * dtype.itemsize
            continue
        if len(props) != 1:
            raise FormatError(path, f"element {name}: only a lone list property is supported")
        count_type, item_type = lists[0][1]
        n = int(np.frombuffer(data, order + count_type, 1, offset)[0]) if count else 3
        dtype = np.dtype([("n", order + count_type), ("i", order + item_type, (n,))])
        if offset + count * dtype.itemsize > len(data):
            raise FormatError(path, f"element {name}: file ends before its {count} rows")
        rows = np.frombuffer(data, dtype, count, offset)
        if count and np.any(rows["n"] != n):
            raise FormatError(path, f"element {name}: only lists of one length are supported (got {n} and others)")
        out[name] = rows["i"].astype(np.int64)
        offset += count * dtype.itemsize
    return out


def _read_ascii(path: Path, data: bytes, offset: int, elements: list) -> dict:
    lines = iter(data[offset:].decode("ascii", "replace").splitlines())
    out = {}
    for name, count, props in elements:
        rows = [next(lines, None) for _ in range(count)]
        if any(r is None for r in rows):
            raise FormatError(path, f"element {name}: file ends before its {count} rows")
        try:
            if any(isinstance(p[1], tuple) for p in props):
                lists = [[int(v) for v in r.split()[1:]] for r in rows]
                out[name] = np.array(lists, dtype=np.int64).reshape(count, -1) if count else np.zeros((0, 3), int)
            else:
                values = np.array([r.split() for r in rows], dtype=float).reshape(count, len(props))
                out[name] = {p: values[:, k].astype(t) for k, (p, t) in enumerate(props)}
        except ValueError:
            raise FormatError(path, f"element {name}: expected {len(props)} numbers per row") from None
    return out


def _read(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: PLY file not found")
    data = path.read_bytes()
    fmt, elements, offset = _parse_header(path, data)
    if not any(name == "vertex" for name, _, _ in elements):
        raise FormatError(path, "no 'element vertex' in the header")
    if fmt == "ascii":
        return _read_ascii(path, data, offset, elements)
    return _read_binary(path, data, offset, elements, FORMATS[fmt])


def _vertex_arrays(path, vertex) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    names = vertex.dtype.names if isinstance(vertex, np.ndarray) else tuple(vertex)
    if not {"x", "y", "z"} <= set(names):
        raise FormatError(path, "vertex element: expected properties x, y, z")
    positions = np.column_stack([vertex[a] for a in "xyz"]).astype(np.float64)
    normals = (np.column_stack([vertex[a] for a in ("nx", "ny", "nz")]).astype(np.float32)
               if {"nx", "ny", "nz"} <= set(names) else None)
    colors = (np.column_stack([vertex[a] for a in ("red", "green", "blue")]).astype(np.uint8)
              if {"red", "green", "blue"} <= set(names) else np.full((len(positions), 3), 128, np.uint8))
    return positions, normals, colors


def read_points_ply(path: str | Path) -> PointCloud:
    """A PLY cloud (the vertex element; faces are ignored); missing normals are zeros."""
    positions, normals, colors = _vertex_arrays(path, _read(path)["vertex"])
    return PointCloud(positions, np.zeros_like(positions, np.float32) if normals is None else normals, colors)


def read_mesh_ply(path: str | Path) -> TriangleMesh:
    """A PLY triangle mesh (faces with three vertex indices)."""
    elements = _read(path)
    positions, normals, colors = _vertex_arrays(path, elements["vertex"])
    faces = elements.get("face", np.zeros((0, 3), np.int64))
    if isinstance(faces, dict) or faces.ndim != 2 or (len(faces) and faces.shape[1] != 3):
        raise FormatError(path, "face element: expected triangles (lists of 3 vertex indices)")
    try:
        return TriangleMesh(positions, faces.reshape(-1, 3), colors, normals)
    except ValueError as exc:
        raise FormatError(path, str(exc)) from None
