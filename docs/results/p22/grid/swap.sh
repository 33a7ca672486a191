#!/bin/bash
# replace the old-code worker 1 (reads queue.txt only) by a new-code worker once its current cell ends
while pgrep -P 3230 -f eval-push >/dev/null; do sleep 5; done
kill 3230
cd /work/runs/p22/grid && ./worker.sh > worker3.log 2>&1
