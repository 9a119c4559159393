"""A dataset written as N parts on N machines, then joined: ``generate ... --part I/N`` and
``l2world join DIR...`` (launchers: docs/maze-datasets.md).

Part I of N (1-based) writes the shards [floor(S (I-1) / N), floor(S I / N)) of the S shards
a single run would write, with the single run's names, bytes and top-level files
(``dataset.json``, ``tasks.json``), and instead of ``manifest.json`` a part file
``part-IIII-of-NNNN.json``: the manifest the run would write, holding only its shards, plus its
request and shard range. Every part may write into one shared directory (the parts' shards are
disjoint, and a part removes only its own half-written shards) or into a directory of its own.

``join_parts`` checks that the parts are 1..N of one N, from one request (``dataset.json``
and every other top-level file byte-equal), that their shard ranges tile [0, S) and that every
shard file's sha256 equals its part file's and its ``checksums.json``; then writes one
``manifest.json`` equal to a single run's except for the run fields ``generation_seconds``
(here: the sum over the parts) and ``workers`` (here: the sum over the parts).
"""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

from l2world.data.format import (DatasetError, read_json, sha256_file, shard_file,
                                 shard_name, write_json_atomic)

RUN_FIELDS = ("generation_seconds", "workers")
"""Manifest fields that describe the run, not the data: a join sums them over the parts."""

_PART = re.compile(r"^part-(\d{4})-of-(\d{4})\.json$")


def parse_part(text: str | None) -> tuple[int, int] | None:
    """``"I/N"`` -> (I, N) with 1 <= I <= N; None -> None."""
    if text is None:
        return None
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", str(text))
    if not m or not 1 <= int(m.group(1)) <= int(m.group(2)) <= 9999:
        raise DatasetError(f"--part must be I/N with 1 <= I <= N <= 9999, got {text!r}")
    return int(m.group(1)), int(m.group(2))


def part_file(part: tuple[int, int]) -> str:
    return f"part-{part[0]:04d}-of-{part[1]:04d}.json"


def part_range(n_shards: int, part: tuple[int, int]) -> range:
    """Shard indices of part (I, N): contiguous, disjoint, together [0, n_shards)."""
    i, n = part
    if n > n_shards:
        raise DatasetError(f"--part {i}/{n}: the set has only {n_shards} shards; use N <= "
                           f"{n_shards}")
    return range(n_shards * (i - 1) // n, n_shards * i // n)


def finished_parts(d: Path) -> dict[int, set[int]]:
    """N -> the parts I of N whose part file is in ``d`` (a part writes it last)."""
    found: dict[int, set[int]] = {}
    for p in d.iterdir() if d.is_dir() else ():
        if m := _PART.match(p.name):
            found.setdefault(int(m.group(2)), set()).add(int(m.group(1)))
    return found


def write_part(root: Path, part: tuple[int, int], request: dict, shards: range,
               manifest: dict) -> Path:
    """Write part file of ``part`` (its shards' manifest) into ``root``; returns its path."""
    path = root / part_file(part)
    write_json_atomic(path, {"part": part[0], "of": part[1], "shard_range": [shards.start,
                             shards.stop], "request": request, "manifest": manifest})
    return path


def _parts(dirs: list[Path]) -> dict[int, tuple[Path, dict]]:
    found: dict[int, tuple[Path, dict]] = {}
    for d in dirs:
        if not d.is_dir():
            raise DatasetError(f"{d}: no such directory")
        for p in sorted(d.iterdir()):
            if not _PART.match(p.name):
                continue
            info = read_json(p)
            if info["part"] in found and found[info["part"]][0] != d:
                raise DatasetError(f"{p}: part {info['part']} also in {found[info['part']][0]}")
            found[info["part"]] = (d, info)
    if not found:
        raise DatasetError(f"{', '.join(map(str, dirs))}: no part-IIII-of-NNNN.json files "
                           "(run generate with --part I/N first)")
    return found


def _check_same(parts: dict[int, tuple[Path, dict]]) -> tuple[int, dict]:
    (d0, first), n = parts[min(parts)], parts[min(parts)][1]["of"]
    missing = sorted(set(range(1, n + 1)) - set(parts))
    if missing or any(info["of"] != n for _, info in parts.values()):
        raise DatasetError(f"join: need parts 1..{n} of {n}; missing {missing}, found "
                           f"{sorted((i, info['of']) for i, (_, info) in parts.items())}")
    head = {k: v for k, v in first["manifest"].items() if k not in RUN_FIELDS + ("shards",)}
    for i, (d, info) in sorted(parts.items()):
        if info["request"] != first["request"] or read_json(d / "dataset.json") != first[
                "request"]:
            raise DatasetError(f"{d / part_file((i, n))}: made from another request than "
                               f"{d0 / part_file((min(parts), n))}")
        other = {k: v for k, v in info["manifest"].items() if k not in RUN_FIELDS + ("shards",)}
        if other != head:
            diff = sorted(k for k in set(head) | set(other) if head.get(k) != other.get(k))
            raise DatasetError(f"{d / part_file((i, n))}: manifest differs in {', '.join(diff)}")
    stops = [0] + [parts[i][1]["shard_range"][1] for i in range(1, n + 1)]
    for i in range(1, n + 1):
        start, stop = parts[i][1]["shard_range"]
        names = [e["name"] for e in parts[i][1]["manifest"]["shards"]]
        if start != stops[i - 1] or names != [shard_name(k) for k in range(start, stop)]:
            raise DatasetError(f"part {i}/{n}: shards {names} do not continue at shard {stops[i - 1]}")
    return n, first


def _top_files(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in d.iterdir() if p.is_file()
            and not _PART.match(p.name) and p.name != "manifest.json" and ".tmp" not in p.name}


def _verify_shard(d: Path, entry: dict) -> None:
    folder = d / entry["name"]
    try:
        stored = read_json(folder / "checksums.json")
    except DatasetError:
        raise DatasetError(f"{folder}: missing or unreadable checksums.json") from None
    if stored != entry:
        raise DatasetError(f"{folder}/checksums.json: differs from its part file's entry")
    for key, meta in entry["files"].items():
        path = shard_file(folder, key, meta)  # KEY.npy, or a compressed store's file
        if not path.exists() or sha256_file(path) != meta["sha256"]:
            raise DatasetError(f"{path}: missing or checksum mismatch")


def _place(src: Path, dst: Path) -> None:
    """Hard-link (same file system) or copy the file ``src`` to ``dst``."""
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def join_parts(dirs, out: str | Path | None = None) -> Path:
    """Verify the parts found in ``dirs`` and write the joined set's ``manifest.json`` into
    ``out`` (default: the one directory all parts share); returns that directory."""
    dirs = list(dict.fromkeys(Path(d).resolve() for d in dirs))
    parts = _parts(dirs)
    n, first = _check_same(parts)
    used = sorted({d for d, _ in parts.values()})
    top = _top_files(used[0])
    for d in used[1:]:
        if _top_files(d) != top:
            raise DatasetError(f"{d}: top-level files differ from {used[0]}'s "
                               f"({', '.join(sorted(set(top) ^ set(_top_files(d))))} or contents)")
    for d, info in parts.values():
        for entry in info["manifest"]["shards"]:
            _verify_shard(d, entry)
    if out is None:
        if len(used) > 1:
            raise DatasetError(f"join: the parts lie in {len(used)} directories; give --out DIR")
        root = used[0]
    else:
        root = Path(out).resolve()
        if root not in used and root.exists() and any(root.iterdir()):
            raise DatasetError(f"{root}: exists and is not empty; choose another --out")
        root.mkdir(parents=True, exist_ok=True)
        for name, data in top.items():
            if not (root / name).exists():
                (root / name).write_bytes(data)
        for d, info in parts.values():
            if d == root:
                continue
            for entry in info["manifest"]["shards"]:
                (root / f"{entry['name']}.tmp-join").mkdir(exist_ok=True)
                for f in (d / entry["name"]).iterdir():
                    _place(f, root / f"{entry['name']}.tmp-join" / f.name)
                os.replace(root / f"{entry['name']}.tmp-join", root / entry["name"])
    infos = [parts[i][1] for i in range(1, n + 1)]
    manifest = dict(first["manifest"])
    manifest["shards"] = [e for info in infos for e in info["manifest"]["shards"]]
    manifest["generation_seconds"] = round(sum(i["manifest"]["generation_seconds"]
                                               for i in infos), 3)
    manifest["workers"] = sum(i["manifest"]["workers"] for i in infos)
    from l2world.data.writer import write_manifest  # (the writer imports this module)
    write_manifest(root, manifest)
    for p in root.iterdir():  # the manifest now holds what they held
        if _PART.match(p.name):
            p.unlink()
    return root


def _join(a) -> None:
    print(f"dataset ready: {join_parts(a.dirs, a.out)}")


def add_parser(sub) -> None:
    """The ``join`` subcommand of ``l2world``."""
    j = sub.add_parser("join", help="verify the parts of a set made with generate --part I/N "
                                    "and write its manifest")
    j.add_argument("dirs", nargs="+", metavar="DIR", help="directories holding the parts")
    j.add_argument("--out", metavar="DIR", help="joined set (default: the parts' one directory)")
    j.set_defaults(func=_join)
