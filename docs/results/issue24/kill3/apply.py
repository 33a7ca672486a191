"""apply.py FILE FUNC OLD NEW: replace OLD by NEW once inside the ``def FUNC`` block of FILE.

Exits non-zero (and changes nothing) unless OLD occurs exactly once in that block.
"""

import re
import sys

path, func, old, new = sys.argv[1:5]
with open(path) as source:
    text = source.read()
match = re.search(rf"^(\s*)def {re.escape(func)}\(", text, re.M)
if match is None:
    sys.exit(f"no def {func} in {path}")
start = match.start()
following = re.search(rf"^{match.group(1)}(def |class |@)", text[match.end():], re.M)
end = match.end() + following.start() if following else len(text)
block = text[start:end]
if block.count(old) != 1:
    sys.exit(f"{old!r} occurs {block.count(old)} times in {func}")
with open(path, "w") as out:
    out.write(text[:start] + block.replace(old, new) + text[end:])
