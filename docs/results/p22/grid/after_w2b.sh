#!/bin/bash
# the V_θ retrain, then a second eval-push worker (w2 has ended)
/work/runs/p22/vret/vret.sh > /work/runs/p22/vret/vret.log 2>&1
cd /work/runs/p22/grid && ./worker.sh > worker2.log 2>&1
