#!/bin/bash
# hand-applied reader mutants (other than the split ones) against the new reader tests; one line per mutant
cd /work/wt24
F=pipeline/archive/reader.py
T=tests/pipeline/test_archive_reader_validation.py
A=docs/results/issue24/kill3/apply.py
run() { name=$1; func=$2; old=$3; new=$4; k=$5
  .venv/bin/python $A $F "$func" "$old" "$new" || { echo "$name APPLY-FAILED"; return; }
  out=$(PYTHONPATH=$PWD OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python -m pytest "$T" -k "$k" -q -p no:cacheprovider --no-header 2>&1)
  echo "$name: $(echo "$out" | tail -1) | $(echo "$out" | grep -E '^E ' | head -2 | tr '\n' ' ' | cut -c1-220)"
  git checkout -q $F
}
run trusted_decode_16 _trusted_decode "return decode(data)" "return decode(None)" non_canonical
run recovered_or_3 recovered_or "copy.is_file() and is_finished(copy) else" "(copy.is_file() and is_finished(copy)) and False else" recovered_or
run recovered_or_5 recovered_or "copy.is_file() and is_finished(copy)" "copy.is_file() or is_finished(copy)" recovered_or
run recovered_or_6 recovered_or "is_finished(copy)" "is_finished(None)" recovered_or
run iter_quarantine_5 iter_quarantine "(message.data, message.log_time)" "(message.data, None)" quarantine_records
run iter_quarantine_7 iter_quarantine "(message.data, message.log_time)" "(message.data, )" quarantine_records
run iter_quarantine_8 iter_quarantine 'ArchiveError(f"{segment.name}: bad quarantine envelope: {exc}")' 'ArchiveError(None)' quarantine_records
run check_8 check "self.reports[segment] = report" "self.reports[segment] = None" check_keeps
run end_segment_4 end_segment "            continue" "            break" widths_that_differ
run end_segment_6 end_segment "len(widths) > 1" "len(widths) > 2" widths_that_differ
git status --short $F
# second round (end_segment_6 again, against the file-order test; iter_raw_10)
run end_segment_6b end_segment "len(widths) > 1" "len(widths) > 2" inside_a_segment
run iter_raw_10 iter_raw "self.strict if strict is None else strict" "self.strict if (strict is None) or True else strict" strict_argument
git status --short $F
