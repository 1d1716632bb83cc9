"""The repository's shape, as docs/method.md states it: libvitrail's parts (model, solvers, io, ...)
depend on each other without cycles, `model/` is the base layer that includes no other part, each
part's bindings live in libvitrail/python/<part>/ and bind only the part's own headers beside the
model, and nothing tracked points outside the repository."""
from __future__ import annotations

import os
import re
import subprocess

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
LIB = os.path.join(REPO, "libvitrail")
INCLUDE = re.compile(r'#include "vitrail/([a-z_]+)/[a-z_]+\.h"')


def parts():
    return sorted(os.listdir(os.path.join(LIB, "include", "vitrail")))


def part_files(part):
    for root in (os.path.join(LIB, "src", part), os.path.join(LIB, "include", "vitrail", part)):
        for dirpath, _, names in os.walk(root):
            for n in names:
                if n.endswith((".h", ".cpp")):
                    yield os.path.join(dirpath, n)


def includes_of(path):
    with open(path, encoding="utf-8") as f:
        return set(INCLUDE.findall(f.read()))


def dependency_graph():
    graph = {}
    for part in parts():
        if not os.path.isdir(os.path.join(LIB, "include", "vitrail", part)):
            continue
        graph[part] = set()
        for path in part_files(part):
            graph[part] |= includes_of(path) - {part}
    return graph


def test_model_is_the_base_layer():
    offending = {os.path.relpath(p, REPO): sorted(includes_of(p) - {"model"})
                 for p in part_files("model") if includes_of(p) - {"model"}}
    assert not offending, f"model/ must include no other part: {offending}"


def test_parts_depend_on_each_other_without_cycles():
    graph = dependency_graph()
    assert {"model", "solvers", "recovery", "relight", "tiers"} <= set(graph), sorted(graph)
    unknown = {p: sorted(d - set(graph)) for p, d in graph.items() if d - set(graph)}
    assert not unknown, f"includes of parts that do not exist: {unknown}"
    state = {}

    def visit(part, path):
        if state.get(part) == "done":
            return
        assert state.get(part) != "open", f"include cycle: {' -> '.join(path + [part])}"
        state[part] = "open"
        for dep in sorted(graph[part]):
            visit(dep, path + [part])
        state[part] = "done"

    for part in graph:
        visit(part, [])


def test_each_binding_file_binds_its_own_part():
    # libvitrail/python/<part>/<name>.cpp binds include/vitrail/<part>/<name>.h; main.cpp and
    # common.h are the module's own.
    root = os.path.join(LIB, "python")
    wrong = []
    for part in os.listdir(root):
        if not os.path.isdir(os.path.join(root, part)):
            continue
        for name in os.listdir(os.path.join(root, part)):
            if not name.endswith(".cpp"):
                continue
            header = os.path.join(LIB, "include", "vitrail", part, name[:-4] + ".h")
            if not os.path.exists(header):
                wrong.append(f"{part}/{name}: no include/vitrail/{part}/{name[:-4]}.h")
                continue
            text = open(os.path.join(root, part, name), encoding="utf-8").read()
            # Its header, directly or through the bindings' own header of the same name beside it.
            local = os.path.join(root, part, name[:-4] + ".h")
            if os.path.exists(local):
                text += open(local, encoding="utf-8").read()
            if f'#include "vitrail/{part}/{name[:-4]}.h"' not in text:
                wrong.append(f"{part}/{name}: does not include its header")
    assert not wrong, wrong


def test_nothing_tracked_points_outside_the_repository():
    try:
        files = subprocess.run(["git", "-C", REPO, "ls-files"], capture_output=True, text=True, check=True).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    outside = re.compile(r"\.\./shared|DESIGN\.md")
    hits = []
    for rel in files:
        if rel.endswith((".png", ".exr", ".zip", ".npy", ".npz")) or rel == "tests/python/test_layout.py":
            continue
        path = os.path.join(REPO, rel)
        try:
            with open(path, encoding="utf-8") as f:
                for i, line in enumerate(f, 1):
                    if outside.search(line):
                        hits.append(f"{rel}:{i}")
        except (UnicodeDecodeError, FileNotFoundError, IsADirectoryError):
            continue
    assert not hits, f"files that point outside the repository: {hits[:20]}"
