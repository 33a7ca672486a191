#!/bin/bash
# hand-applied reader split mutants against the new split test; one line per mutant
cd /work/wt24
F=pipeline/archive/reader.py
T="tests/pipeline/test_archive_reader.py::test_split_defaults_are_val_0_1_test_0_1_seed_0_and_follow_the_documented_hash"
run() { name=$1; func=$2; old=$3; new=$4
  .venv/bin/python docs/results/issue24/kill3/apply.py $F "$func" "$old" "$new" || { echo "$name APPLY-FAILED"; return; }
  out=$(PYTHONPATH=$PWD OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python -m pytest "$T" -q -p no:cacheprovider --no-header 2>&1)
  echo "$name: $(echo "$out" | tail -1) | $(echo "$out" | grep -E '^E ' | head -2 | tr '\n' ' ' | cut -c1-220)"
  git checkout -q $F
}
run split_of_1 split_of "seed: int = 0) -> int:" "seed: int = 1) -> int:"
run split_of_25 split_of 'int.from_bytes(digest, "little")' 'int.from_bytes(digest, )'
run episode_split_1 episode_split "val_frac: float = 0.1," "val_frac: float = 1.1,"
run episode_split_2 episode_split "test_frac: float = 0.1," "test_frac: float = 1.1,"
run episode_split_3 episode_split "seed: int = 0" "seed: int = 1"
run assign_split_1 assign_split "val_frac: float = 0.1," "val_frac: float = 1.1,"
run assign_split_2 assign_split "test_frac: float = 0.1," "test_frac: float = 1.1,"
run assign_split_3 assign_split "seed: int = 0" "seed: int = 1"
run assign_split_8 assign_split "np.asarray(episode_ids, np.int64)" "np.asarray(episode_ids, None)"
run assign_split_10 assign_split "np.asarray(episode_ids, np.int64)" "np.asarray(episode_ids, )"
run assign_split_11 assign_split "episode_ids.shape or collector_ids" "episode_ids.shape and collector_ids"
run assign_split_15 assign_split '"collector_ids and episode_ids must both have shape (N,)"' 'None'
run assign_split_16 assign_split '"collector_ids and episode_ids must both have shape (N,)"' '"XXcollector_ids and episode_ids must both have shape (N,)XX"'
run assign_split_17 assign_split '"collector_ids and episode_ids must both have shape (N,)"' '"collector_ids and episode_ids must both have shape (n,)"'
run assign_split_18 assign_split '"collector_ids and episode_ids must both have shape (N,)"' '"COLLECTOR_IDS AND EPISODE_IDS MUST BOTH HAVE SHAPE (N,)"'
run assign_split_21 assign_split "np.empty(len(episode_ids), np.int8)" "np.empty(len(episode_ids), None)"
run assign_split_23 assign_split "np.empty(len(episode_ids), np.int8)" "np.empty(len(episode_ids), )"
run assign_split_36 assign_split "for e in unique], np.int8)" "for e in unique], None)"
run assign_split_38 assign_split "for e in unique], np.int8)" "for e in unique], )"
git status --short
