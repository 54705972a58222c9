#!/usr/bin/env bash
# Stops the test cluster of tests/slurm/setup_cluster.sh: its jobs, slurmd, slurmctld, munged (by their pid
# files). Packages, /etc/slurm/slurm.conf and the munge key stay, so the next setup is quick.
set -uo pipefail

STATE=${VICT_SLURM_STATE:-/var/lib/vict-slurm-test}

say() { echo "teardown_cluster: $*"; }

stop() {  # pidfile name
  local pidf=$1 name=$2 pid
  [ -f "$pidf" ] || { say "$name: no pid file"; return 0; }
  pid=$(cat "$pidf")
  if kill -0 "$pid" 2>/dev/null; then
    kill "$pid"
    for _ in $(seq 40); do kill -0 "$pid" 2>/dev/null || break; sleep 0.5; done
    if kill -0 "$pid" 2>/dev/null; then say "$name (pid $pid) ignores SIGTERM; SIGKILL"; kill -9 "$pid"; fi
    say "stopped $name (pid $pid)"
  else
    say "$name (pid $pid) was not running"
  fi
  rm -f "$pidf"
}

if command -v scancel >/dev/null && scontrol ping 2>/dev/null | grep -q 'is UP'; then
  scancel --user="$(id -un)" 2>/dev/null || true
fi
stop "$STATE/run/slurmd.pid" slurmd
stop "$STATE/run/slurmctld.pid" slurmctld
stop /run/munge/munged.pid munged
