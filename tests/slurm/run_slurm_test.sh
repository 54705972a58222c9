#!/usr/bin/env bash
# The test study (config/test.yaml) locally and through SLURM (`--executor slurm --profile profiles/slurm`),
# then: the same results/tables/metrics.csv, every job of the SLURM run ran as a SLURM job that COMPLETED.
# Needs a running cluster (tests/slurm/setup_cluster.sh; `make test-slurm` does both and the teardown).
#
# Both runs use one snapshot of the working tree (tracked and untracked, not ignored files), or of commit
# VICT_SLURM_REV, copied into the scratch folder first, so edits made in the checkout while the test runs
# change neither run. The Snakefile puts its own folder on PYTHONPATH, so the jobs import vict from there.
#
# Environment: VICT_SLURM_WORK  scratch folder (default: a new /tmp/vict-slurm-test.XXXXXX, kept on failure)
#              VICT_SLURM_REV   a commit to test instead of the working tree (git archive)
#              VICT_SLURM_JOBS  jobs in the SLURM queue at once (default 4)
#              SNAKEMAKE        the snakemake to use (default: .venv/bin/snakemake of this checkout)
set -euo pipefail

REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
SNAKEMAKE=${SNAKEMAKE:-$REPO/.venv/bin/snakemake}
PYTHON=$(dirname "$SNAKEMAKE")/python
JOBS=${VICT_SLURM_JOBS:-4}
WORK=${VICT_SLURM_WORK:-$(mktemp -d /tmp/vict-slurm-test.XXXXXX)}
TABLE=results/tables/metrics.csv

say() { echo "run_slurm_test: $*"; }
fail() { echo "run_slurm_test: FAIL: $*" >&2; echo "run_slurm_test: scratch folder kept: $WORK" >&2; exit 1; }

[ -x "$SNAKEMAKE" ] || fail "no snakemake at $SNAKEMAKE (make the venv first: make .venv/bin/vict)"
"$PYTHON" -c 'import snakemake_executor_plugin_slurm' 2>/dev/null \
  || fail "snakemake-executor-plugin-slurm is not installed in $(dirname "$SNAKEMAKE")/.. (pip install -r requirements.txt)"
command -v sbatch >/dev/null && scontrol ping 2>/dev/null | grep -q 'is UP' \
  || fail "no SLURM controller answers (run tests/slurm/setup_cluster.sh first)"

mkdir -p "$WORK"
SRC=$WORK/src
rm -rf "$SRC" "$WORK/local" "$WORK/slurm" && mkdir -p "$SRC"
if [ -n "${VICT_SLURM_REV:-}" ]; then
  say "scratch folder $WORK; commit $(git -C "$REPO" rev-parse --short "$VICT_SLURM_REV") in $SRC"
  git -C "$REPO" archive "$VICT_SLURM_REV" | tar -xf - -C "$SRC"
else
  say "scratch folder $WORK; snapshot of the working tree $REPO (at $(git -C "$REPO" rev-parse --short HEAD)) in $SRC"
  git -C "$REPO" ls-files -z --cached --others --exclude-standard \
    | (cd "$REPO" && tar --null --ignore-failed-read -T - -cf - 2>/dev/null) | tar -xf - -C "$SRC"
fi
cd "$SRC"
# SfM on one thread in both runs: COLMAP's multi-threaded matching is not reproducible from run to run (rule
# sfm on the test video, three local runs with 2 threads: 1743, 1681 and 1686 points, DSC 0.904 vs 0.934
# downstream; with 1 thread: 1682 each, bit for bit), whichever executor runs it.
COMMON=(-s "$SRC/Snakefile" --configfile "$SRC/config/test.yaml" --set-threads sfm=1)

# 1. Local.
say "local run: snakemake --cores 2"
t0=$(date +%s)
"$SNAKEMAKE" "${COMMON[@]}" -d "$WORK/local" --cores 2 >"$WORK/local.log" 2>&1 \
  || { tail -40 "$WORK/local.log"; fail "the local run failed (log: $WORK/local.log)"; }
t1=$(date +%s)
say "local run done in $((t1 - t0)) s"

# 2. SLURM. No slurmdbd on the test cluster, so `sacct` cannot answer: status through squeue (the cluster
# keeps finished jobs for MinJobAge=600 s), no account; keep the logs of successful jobs for the checks.
say "SLURM run: snakemake --executor slurm --profile profiles/slurm --jobs $JOBS"
"$SNAKEMAKE" "${COMMON[@]}" -d "$WORK/slurm" --executor slurm --profile "$SRC/profiles/slurm" --jobs "$JOBS" \
  --slurm-status-command squeue --slurm-no-account --slurm-keep-successful-logs \
  --slurm-init-seconds-before-status-checks 10 >"$WORK/slurm.log" 2>&1 \
  || { tail -60 "$WORK/slurm.log"; fail "the SLURM run failed (log: $WORK/slurm.log)"; }
t2=$(date +%s)
say "SLURM run done in $((t2 - t1)) s"

# 3. Every job of the SLURM run but `rule all` (a local rule: it only gathers inputs) was submitted to SLURM,
#    left its log in .snakemake/slurm_logs/rule_<name>/[<wildcards>/]<slurm job id>.log, and squeue
#    --states=all says COMPLETED for each id.
FAILED=
"$PYTHON" - "$WORK" <<'EOF' || FAILED="the SLURM jobs check failed"
import re, subprocess, sys
from pathlib import Path

work = Path(sys.argv[1])
log = (work / "slurm.log").read_text()
done = re.findall(r"(\d+) of (\d+) steps \(100%\) done", log)
assert done, "the SLURM run's log has no '... steps (100%) done'"
n_jobs = int(done[-1][1])
remote = re.findall(r"^rule (\w+):$", log, re.M)
local = re.findall(r"^localrule (\w+):$", log, re.M)
assert set(local) <= {"all"}, f"jobs run outside SLURM: {local}"
assert len(remote) + len(local) == n_jobs, f"{n_jobs} jobs, {len(remote)} rule and {len(local)} localrule blocks"
sub = re.findall(r"has been submitted with SLURM jobid (\d+) \(log: ([^)]+)\)", log)
assert len(sub) == len(remote), f"{len(remote)} jobs for SLURM but {len(sub)} submissions"
ids = {}
for jid, path in sub:
    p = Path(path)
    assert p.is_file() and p.stem == jid, f"no SLURM log {p} for SLURM job {jid}"
    ids[jid] = next(d for d in p.parts if d.startswith("rule_"))[len("rule_"):]
out = subprocess.run(["squeue", "--states=all", "--noheader", "--format=%i|%T|%N|%C|%m",
                      "--jobs", ",".join(ids)], capture_output=True, text=True, check=True).stdout
state = {line.split("|")[0]: line.split("|")[1:] for line in out.splitlines() if line}
missing = sorted(set(ids) - set(state), key=int)
assert not missing, f"squeue does not know SLURM jobs {missing}"
bad = {i: s for i, s in state.items() if s[0] != "COMPLETED"}
assert not bad, f"SLURM jobs not COMPLETED: {bad}"
print(f"run_slurm_test: {len(ids)} of {n_jobs} jobs ran as SLURM jobs {min(ids, key=int)}-{max(ids, key=int)}, "
      f"all COMPLETED (the other: local rule {', '.join(local) or '-'})")
for i in sorted(ids, key=int):
    print(f"  SLURM job {i:>4}  {ids[i]:<22} {state[i][0]:<10} node {state[i][1]}  cpus {state[i][2]}  mem {state[i][3]}")
EOF

# 4. The same metrics: byte for byte, else the differing values.
for d in local slurm; do [ -s "$WORK/$d/$TABLE" ] || fail "$d run wrote no $TABLE"; done
if cmp -s "$WORK/local/$TABLE" "$WORK/slurm/$TABLE"; then
  say "$TABLE identical in both runs ($(($(wc -l <"$WORK/local/$TABLE") - 1)) rows)"
else
  "$PYTHON" - "$WORK/local/$TABLE" "$WORK/slurm/$TABLE" <<'EOF' || true
import sys
import pandas as pd
a, b = (pd.read_csv(p) for p in sys.argv[1:3])
if a.shape != b.shape or list(a.columns) != list(b.columns):
    print("shapes or columns differ:", a.shape, b.shape, list(a.columns), list(b.columns))
else:
    print(a.compare(b, result_names=("local", "slurm")).to_string())
EOF
  FAILED="${FAILED:+$FAILED; }$TABLE differs between the local and the SLURM run"
fi
[ -z "$FAILED" ] || fail "$FAILED"
say "PASS (local $((t1 - t0)) s, SLURM $((t2 - t1)) s)"
if [ -n "${VICT_SLURM_WORK:-}" ]; then say "scratch folder kept: $WORK"; else rm -rf "$WORK"; fi
