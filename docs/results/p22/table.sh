cd /work/wt22 && PYTHONPATH=$PWD .venv/bin/python -c "
from pathlib import Path
from planners.push_eval import read_trials, summarise_records
from planners.push_report import paired_table
print(paired_table(sorted(summarise_records(read_trials(Path('/work/runs/p22/oracle/eval/push_trials.jsonl'))),key=lambda r:r['controller'])))
"
