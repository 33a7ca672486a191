"""apply.py FILE FUNC OLD NEW: replace OLD by NEW once inside the def FUNC block of FILE (exit 1 if not exactly once)."""
import re, sys
path, func, old, new = sys.argv[1:5]
s = open(path).read()
m = re.search(rf"^(\s*)def {re.escape(func)}\(", s, re.M)
start = m.start()
nxt = re.search(rf"^{m.group(1)}(def |class |@)", s[m.end():], re.M)
end = m.end() + nxt.start() if nxt else len(s)
block = s[start:end]
if block.count(old) != 1:
    sys.exit(f"{old!r} occurs {block.count(old)} times in {func}")
open(path, "w").write(s[:start] + block.replace(old, new) + s[end:])
