"""Static import graph of rma3c_ray (run from the repository root): counts top-level imports and imports inside
functions, and prints every import cycle (strongly connected component). `-v` lists the in-function imports.
Used for docs/architecture.md's before/after figures; `lint-imports` is the check CI runs."""

import ast
import pathlib
import sys
import collections

root = pathlib.Path("rma3c_ray")
mods = {}
for p in root.rglob("*.py"):
    parts = list(p.with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    mods[".".join(parts)] = p


def resolve(mod, node, ispkg):
    if node.level == 0:
        base = node.module
    else:
        parts = mod.split(".")
        if not ispkg:
            parts = parts[:-1]
        parts = parts[: len(parts) - (node.level - 1)]
        base = ".".join(parts + ([node.module] if node.module else []))
    return base


edges = collections.defaultdict(set)
deferred = collections.defaultdict(set)
for mod, p in mods.items():
    tree = ast.parse(p.read_text())
    ispkg = p.name == "__init__.py"
    top = set(id(n) for n in tree.body)
    for node in ast.walk(tree):
        targets = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            b = resolve(mod, node, ispkg)
            targets = [b + "." + a.name if (b + "." + a.name) in mods else b for a in node.names]
        for t in targets:
            if not t or not t.startswith("rma3c_ray"):
                continue
            while t not in mods and "." in t:
                t = t.rsplit(".", 1)[0]
            if t == mod:
                continue
            (edges if id(node) in top else deferred)[mod].add(t)
print("top-level edges", sum(len(v) for v in edges.values()), "deferred", sum(len(v) for v in deferred.values()))
# SCC on all edges
alle = collections.defaultdict(set)
for d in (edges, deferred):
    for k, v in d.items():
        alle[k] |= v
idx = {}
low = {}
st = []
on = set()
sccs = []
c = [0]
sys.setrecursionlimit(10000)


def sc(v):
    idx[v] = low[v] = c[0]
    c[0] += 1
    st.append(v)
    on.add(v)
    for w in alle[v]:
        if w not in idx:
            sc(w)
            low[v] = min(low[v], low[w])
        elif w in on:
            low[v] = min(low[v], idx[w])
    if low[v] == idx[v]:
        comp = []
        while True:
            w = st.pop()
            on.discard(w)
            comp.append(w)
            if w == v:
                break
        sccs.append(comp)


for m in mods:
    if m not in idx:
        sc(m)
for s in sccs:
    if len(s) > 1:
        print(len(s), sorted(s))
if "-v" in sys.argv:
    for k in sorted(deferred):
        print("DEFERRED", k, "->", sorted(deferred[k]))
