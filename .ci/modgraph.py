#!/usr/bin/env python3
"""Module graph of the crate from its `use crate::`/`use super::`/`crate::` paths (comments and
#[cfg(test)] parts left out): prints the import circles per file module and per top-level module
(layer), and the edges between layers. Exits 1 if there is a circle. Usage: modgraph.py [repo]"""
import os, re, sys
root = os.path.join(sys.argv[1] if len(sys.argv) > 1 else '.', 'src')
mods = {}
for dp, _, fs in os.walk(root):
    for f in fs:
        if not f.endswith('.rs'): continue
        rel = os.path.relpath(os.path.join(dp, f), root)[:-3].split(os.sep)
        if rel[-1] == 'mod': rel = rel[:-1]
        if rel == ['lib']: rel = []
        mods[tuple(rel)] = os.path.join(dp, f)
def strip_tests(t):
    i = t.find('#[cfg(test)]')
    return t if i < 0 else t[:i]
def resolve(cur, path):
    segs = path.split('::')
    if segs[0] == 'crate': base = []; segs = segs[1:]
    elif segs[0] == 'super':
        base = list(cur)
        while segs and segs[0] == 'super': base = base[:-1]; segs = segs[1:]
    elif segs[0] == 'self': base = list(cur); segs = segs[1:]
    else: return None
    best = None
    for k in range(len(segs) + 1):
        cand = tuple(base + segs[:k])
        if cand in mods: best = cand
    return best
edges = {m: set() for m in mods}
for m, p in mods.items():
    t = strip_tests(open(p).read())
    t = re.sub(r'//[^\n]*', '', t)
    # expand use-trees crudely: crate::a::{b, c::d}
    for u in re.finditer(r'\b((?:crate|super|self)(?:::\w+)*)(?:::\{([^;]*?)\})?', t, re.S):
        head = u.group(1); group = u.group(2)
        targets = [head]
        if group:
            for part in re.split(r',', group):
                part = part.strip().split(' as ')[0].strip()
                part = re.sub(r'\{.*', '', part, flags=re.S).strip(':').strip()
                if part: targets.append(head + '::' + part)
        for tgt in targets:
            r = resolve(m, tgt)
            if r is not None and r != m and not (len(r) < len(m) and m[:len(r)] == r):
                edges[m].add(r)
def sccs(nodes, adj):
    idx = {}; low = {}; st = []; on = set(); out = []; c = [0]
    sys.setrecursionlimit(10000)
    def go(v):
        idx[v] = low[v] = c[0]; c[0] += 1; st.append(v); on.add(v)
        for w in adj.get(v, ()):
            if w not in idx: go(w); low[v] = min(low[v], low[w])
            elif w in on: low[v] = min(low[v], idx[w])
        if low[v] == idx[v]:
            comp = []
            while True:
                w = st.pop(); on.discard(w); comp.append(w)
                if w == v: break
            out.append(comp)
    for v in nodes:
        if v not in idx: go(v)
    return out
name = lambda m: '::'.join(m) or 'crate'
bad = [c for c in sccs(list(mods), edges) if len(c) > 1]
print('file-module circles:', len(bad))
for c in bad: print('  ', ', '.join(sorted(map(name, c))))
# top-level layers
ladj = {}
for m, ts in edges.items():
    for t in ts:
        if m and t and m[0] != t[0]: ladj.setdefault(m[0], set()).add(t[0])
lbad = [c for c in sccs(sorted({m[0] for m in mods if m}), ladj) if len(c) > 1]
print('layer circles:', len(lbad))
for c in lbad: print('  ', ', '.join(sorted(c)))
for a in sorted(ladj): print(f'  {a} -> {", ".join(sorted(ladj[a]))}')
sys.exit(1 if bad or lbad else 0)
