import json, sys
a = {(r['setting'], r['seed'], r['axes'], r['speed'], r['auto']): r for r in json.load(open(sys.argv[1]))}
b = {(r['setting'], r['seed'], r['axes'], r['speed'], r['auto']): r for r in json.load(open(sys.argv[2]))}
keys = [k for k in b if k in a]
from collections import Counter
sa, sb = Counter(), Counter()
for k in sorted(keys, key=str):
    ra, rb = a[k], b[k]
    sa[k[0]] += bool(ra['success']); sb[k[0]] += bool(rb['success'])
    if (ra['success'], ra['holes'], ra['collisions']) != (rb['success'], rb['holes'], rb['collisions']):
        print(k, 'A', ra['holes'], ra['collisions'], ra['success'], '-> B', rb['holes'], rb['collisions'], rb['success'])
print('A', dict(sa), 'B', dict(sb), 'n', len(keys))
