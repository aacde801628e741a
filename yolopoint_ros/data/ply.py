"""PLY point clouds (binary little-endian), as Meshlab, CloudCompare and Open3D read them."""

from __future__ import annotations

import os

import numpy as np
from numpy.lib.recfunctions import repack_fields

from yolopoint_ros.data.atomic import atomic_path

# numpy dtype -> PLY property type (the PLY spec's names)
_PLY_TYPES = {np.dtype("<f4"): "float", np.dtype("<f8"): "double", np.dtype("<i4"): "int",
              np.dtype("<u4"): "uint", np.dtype("<i2"): "short", np.dtype("<u2"): "ushort",
              np.dtype("i1"): "char", np.dtype("u1"): "uchar"}


def write_ply(path: str | os.PathLike, vertices: np.ndarray) -> None:
    """Write a 1-D structured array as the vertices of a binary little-endian PLY (atomic).

    Each field is one vertex property in order, e.g. x, y, z (float32) then any scalar fields.
    """
    vertices = repack_fields(np.ascontiguousarray(vertices))  # PLY rows have no padding
    properties = []
    for name in vertices.dtype.names or ():
        kind = _PLY_TYPES.get(vertices.dtype.fields[name][0])
        if kind is None:
            raise ValueError(f"PLY property {name!r} has dtype {vertices.dtype.fields[name][0]}: use one of "
                             f"{', '.join(str(d) for d in _PLY_TYPES)}")
        properties.append(f"property {kind} {name}\n")
    header = ("ply\nformat binary_little_endian 1.0\ncomment written by yolopoint_ros\n"
              f"element vertex {len(vertices)}\n{''.join(properties)}end_header\n")
    with atomic_path(path, suffix=".ply") as tmp, open(tmp, "wb") as out:
        out.write(header.encode("ascii"))
        out.write(vertices.tobytes())
