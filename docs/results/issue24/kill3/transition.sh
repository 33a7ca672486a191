#!/bin/bash
# hand-applied transition mutants against the new edge tests; one line per mutant
cd /work/wt24
F=schemas/transition.py
T="tests/schemas/test_transition_edges.py"
A=docs/results/issue24/kill3/apply.py
run() { name=$1; func=$2; old=$3; new=$4; k=$5
  .venv/bin/python $A $F "$func" "$old" "$new" || { echo "$name APPLY-FAILED"; return; }
  out=$(PYTHONPATH=$PWD OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python -m pytest "$T" -k "$k" -q -p no:cacheprovider --no-header 2>&1)
  echo "$name: $(echo "$out" | tail -1) | $(echo "$out" | grep -E '^E ' | head -2 | tr '\n' ' ' | cut -c1-220)"
  git checkout -q $F
}
run layout_from_metadata_15 _layout_from_metadata 'decode("utf-8", errors="replace")' 'decode("utf-8", )' utf8
run layout_from_metadata_18 _layout_from_metadata 'errors="replace"' 'errors="XXreplaceXX"' utf8
run layout_from_metadata_19 _layout_from_metadata 'errors="replace"' 'errors="REPLACE"' utf8
run flat_values_4 _flat_values 'column.chunks], column.type.value_type)' 'column.chunks], None)' no_chunks
run flat_values_6 _flat_values 'column.chunks], column.type.value_type)' 'column.chunks], )' no_chunks
T=tests/pipeline/test_archive_reader_validation.py
run decode_layout_35 decode_layout 'validate(full=True)' 'validate(full=None)' decode_layout_takes
run decode_layout_36 decode_layout 'validate(full=True)' 'validate(full=False)' decode_layout_takes
git status --short $F
