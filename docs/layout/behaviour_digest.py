"""Digest of every result a behaviour.sh run wrote: summary numbers and array hashes."""
import hashlib, json, sys
from pathlib import Path
import numpy as np
out = Path(sys.argv[1])
def h(a): return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()[:16]
for d in sorted(p for p in out.iterdir() if p.is_dir()):
    s = d / "summary.json"
    if s.exists():
        j = json.loads(s.read_text())
        keep = {k: j.get(k) for k in ("status", "iterations", "cost", "stop", "max_gap")}
        print(d.name, "summary", json.dumps(keep, sort_keys=True))
        for st in j.get("stages", []):
            print(d.name, "stage", st.get("solver"), st.get("iterations"), repr(st.get("cost")), st.get("status"))
    for f in sorted(d.glob("*.npz")):
        z = np.load(f, allow_pickle=False)
        for k in sorted(z.files):
            if "time" in k and "times" != k: continue
            print(d.name, f.name, k, h(z[k]))
    for f in sorted(d.glob("*.csv")):
        lines = f.read_text().splitlines()
        print(d.name, f.name, len(lines), hashlib.sha256("\n".join(lines).encode()).hexdigest()[:16])
c = out / "W2c.out"
if c.exists():
    print("W2c last", c.read_text().splitlines()[-1].rsplit(" solve_time_s", 1)[0])
    sol = out / "W2c" / "solution.csv"
    if sol.exists(): print("W2c solution.csv", hashlib.sha256(sol.read_bytes()).hexdigest()[:16])
