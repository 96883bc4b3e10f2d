#!/usr/bin/env python3
"""A larger model for the splat viewer's load-time measurement, made cheaply
from a trained one: every Gaussian of an INRIA-layout .ply is split into
copies the way 3DGS densification splits (positions drawn from the parent
Gaussian, scales divided by 1.6 per doubling of the count, same opacity and
SH), until the model holds TARGET Gaussians. Deterministic (seeded).

    benchmarks/viewer_model.py IN.ply OUT.ply [TARGET=190000]
"""

import math
import random
import struct
import sys


def read_ply(path):
    with open(path, "rb") as f:
        header = b""
        while not header.endswith(b"end_header\n"):
            line = f.readline()
            if not line:
                sys.exit(f"{path}: no end_header")
            header += line
        lines = header.decode("ascii").splitlines()
        if "format binary_little_endian 1.0" not in lines:
            sys.exit(f"{path}: not a binary little-endian PLY")
        count = next(int(l.split()[2]) for l in lines if l.startswith("element vertex"))
        props = [l.split()[2] for l in lines if l.startswith("property float")]
        size = 4 * len(props)
        data = f.read(count * size)
        if len(data) != count * size:
            sys.exit(f"{path}: {len(data)} bytes of vertex data, expected {count * size}")
    return lines, props, [struct.unpack_from(f"<{len(props)}f", data, i * size) for i in range(count)]


def rotation(w, x, y, z):
    n = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
    w, x, y, z = w / n, x / n, y / n, z / n
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]


def main():
    if len(sys.argv) not in (3, 4):
        sys.exit(__doc__)
    src, dst = sys.argv[1], sys.argv[2]
    target = int(sys.argv[3]) if len(sys.argv) == 4 else 190000
    lines, props, rows = read_ply(src)
    at = {p: i for i, p in enumerate(props)}
    n = len(rows)
    if target < n:
        sys.exit(f"{src} already holds {n} Gaussians")
    rng = random.Random(0)
    base, extra = divmod(target, n)
    out = []
    for i, r in enumerate(rows):
        m = base + (1 if i < extra else 0)
        if m == 1:
            out.append(r)
            continue
        shrink = math.log(1.6) * math.log2(m)
        s = [math.exp(r[at[f"scale_{a}"]]) for a in range(3)]
        rot = rotation(*(r[at[f"rot_{a}"]] for a in range(4)))
        for _ in range(m):
            local = [rng.gauss(0.0, s[a]) for a in range(3)]
            child = list(r)
            for a, name in enumerate(("x", "y", "z")):
                child[at[name]] += sum(rot[a][k] * local[k] for k in range(3))
            for a in range(3):
                child[at[f"scale_{a}"]] -= shrink
            out.append(child)
    with open(dst, "wb") as f:
        for l in lines:
            if l.startswith("element vertex"):
                l = f"element vertex {len(out)}"
            f.write((l + "\n").encode("ascii"))
        fmt = f"<{len(props)}f"
        f.write(b"".join(struct.pack(fmt, *r) for r in out))
    print(f"{dst}: {len(out)} Gaussians from {n}")


if __name__ == "__main__":
    main()
