#!/usr/bin/env bash
# A single-node SLURM cluster on this machine, for `make test-slurm` (tests/slurm/run_slurm_test.sh).
#
# Idempotent: installs Debian's slurm-wlm and munge when missing (needs root and apt-get), writes
# /etc/slurm/slurm.conf for this host only (the previous one is kept as slurm.conf.vict-backup), creates the
# munge key when missing, starts munged, slurmctld and slurmd directly (containers have no systemd) unless
# they already run, and waits until `sinfo` shows the node idle. tests/slurm/teardown_cluster.sh stops them.
#
# No cgroups (containers rarely delegate cgroup v2) and no slurmdbd: without accounting, `sacct` cannot
# answer, so the test asks the snakemake plugin for `--slurm-status-command squeue`, and MinJobAge=600 keeps
# finished jobs in squeue long enough for the plugin to see how they ended (it wants >= 3 x its first
# status-check interval).
set -euo pipefail

STATE=${VICT_SLURM_STATE:-/var/lib/vict-slurm-test}   # logs, state, pid files of this test cluster
CONF=/etc/slurm/slurm.conf
NODE=$(hostname -s)

say() { echo "setup_cluster: $*"; }
die() { echo "setup_cluster: error: $*" >&2; exit 1; }

[ "$(id -u)" = 0 ] || die "must run as root (it installs packages and starts the SLURM daemons)"

# 1. Packages.
if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null || ! command -v munged >/dev/null \
   || ! command -v sbatch >/dev/null; then
  command -v apt-get >/dev/null || die "slurm-wlm and munge are missing and there is no apt-get to install them"
  say "installing slurm-wlm and munge (apt-get)"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends slurm-wlm munge >/dev/null
fi
say "$(slurmctld -V)"

# 2. slurm.conf for one node: this host, its cores and memory less a margin.
CPUS=$(nproc)
MEM_TOTAL=$(free -m | awk '/^Mem:/ {print $2}')
MARGIN=$(( MEM_TOTAL / 10 > 1024 ? MEM_TOTAL / 10 : 1024 ))
REALMEM=$(( MEM_TOTAL - MARGIN ))
mkdir -p /etc/slurm "$STATE"/{ctld,slurmd,log,run}
NEW=$(mktemp)
cat >"$NEW" <<EOF
# Written by vict tests/slurm/setup_cluster.sh: a one-node test cluster. Not for production.
ClusterName=vict-test
SlurmctldHost=$NODE
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
MpiDefault=none
# No cgroups: track processes by parent pid, bind no tasks.
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
SchedulerType=sched/backfill
SchedulerParameters=bf_interval=5
# Cores and memory are consumable, so threads and mem_mb of each rule are what SLURM hands out.
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
ReturnToService=2
# Finished jobs stay visible to squeue for 10 minutes (the snakemake plugin's status queries).
MinJobAge=600
SlurmctldTimeout=60
SlurmdTimeout=60
InactiveLimit=0
KillWait=10
Waittime=0
StateSaveLocation=$STATE/ctld
SlurmdSpoolDir=$STATE/slurmd
SlurmctldPidFile=$STATE/run/slurmctld.pid
SlurmdPidFile=$STATE/run/slurmd.pid
SlurmctldLogFile=$STATE/log/slurmctld.log
SlurmdLogFile=$STATE/log/slurmd.log
SlurmctldDebug=info
SlurmdDebug=info
NodeName=$NODE NodeAddr=$NODE CPUs=$CPUS RealMemory=$REALMEM State=UNKNOWN
PartitionName=debug Nodes=$NODE Default=YES MaxTime=INFINITE State=UP
EOF
if [ -f "$CONF" ] && ! cmp -s "$NEW" "$CONF"; then
  if ! grep -q 'vict tests/slurm/setup_cluster.sh' "$CONF"; then
    cp -p "$CONF" "$CONF.vict-backup"
    say "kept the previous $CONF as $CONF.vict-backup"
  fi
  CHANGED=1
elif [ ! -f "$CONF" ]; then
  CHANGED=1
else
  CHANGED=0
fi
install -m 644 "$NEW" "$CONF"
rm -f "$NEW"
say "node $NODE: CPUs=$CPUS RealMemory=$REALMEM MB (of $MEM_TOTAL), partition debug"

running() { [ -f "$1" ] && kill -0 "$(cat "$1")" 2>/dev/null; }

# 3. munge: the key, then the daemon as the munge user (it refuses a key it does not own).
MUNGE_PID=/run/munge/munged.pid
install -d -o munge -g munge -m 0755 /run/munge
install -d -o munge -g munge -m 0700 /etc/munge /var/log/munge
install -d -o munge -g munge -m 0711 /var/lib/munge
if [ ! -s /etc/munge/munge.key ]; then
  say "creating /etc/munge/munge.key"
  if command -v mungekey >/dev/null; then mungekey --create --keyfile=/etc/munge/munge.key --force
  else dd if=/dev/urandom of=/etc/munge/munge.key bs=1 count=1024 status=none; fi
fi
chown munge:munge /etc/munge/munge.key && chmod 0400 /etc/munge/munge.key
if running "$MUNGE_PID"; then
  say "munged already runs (pid $(cat "$MUNGE_PID"))"
else
  say "starting munged"
  runuser -u munge -- /usr/sbin/munged --pid-file="$MUNGE_PID"
fi
for _ in $(seq 20); do munge -n </dev/null | unmunge >/dev/null 2>&1 && break; sleep 0.5; done
munge -n </dev/null | unmunge >/dev/null || die "munge does not work (see /var/log/munge/munged.log)"

# 4. slurmctld and slurmd, restarted when the configuration changed.
stop_daemon() {
  local pidf=$1 name=$2
  if running "$pidf"; then
    say "stopping $name (configuration changed)"
    kill "$(cat "$pidf")"
    for _ in $(seq 30); do running "$pidf" || break; sleep 0.5; done
  fi
}
if [ "$CHANGED" = 1 ]; then
  stop_daemon "$STATE/run/slurmd.pid" slurmd
  stop_daemon "$STATE/run/slurmctld.pid" slurmctld
fi
if running "$STATE/run/slurmctld.pid"; then
  say "slurmctld already runs (pid $(cat "$STATE/run/slurmctld.pid"))"
else
  say "starting slurmctld"
  /usr/sbin/slurmctld || die "slurmctld did not start: $(tail -5 "$STATE/log/slurmctld.log" 2>/dev/null)"
fi
for _ in $(seq 30); do scontrol ping 2>/dev/null | grep -q 'is UP' && break; sleep 1; done
scontrol ping | grep -q 'is UP' || die "slurmctld does not answer: $(tail -5 "$STATE/log/slurmctld.log")"
if running "$STATE/run/slurmd.pid"; then
  say "slurmd already runs (pid $(cat "$STATE/run/slurmd.pid"))"
else
  say "starting slurmd"
  /usr/sbin/slurmd || die "slurmd did not start: $(tail -5 "$STATE/log/slurmd.log" 2>/dev/null)"
fi

# 5. Wait for the node: idle (or mixed/allocated when jobs already run); resume it when it came up down.
for i in $(seq 60); do
  state=$(sinfo -h -n "$NODE" -o '%T' 2>/dev/null | head -1)
  case "$state" in
    idle|mixed|allocated|completing) break ;;
    down*|drain*|fail*) [ "$i" = 5 ] && scontrol update NodeName="$NODE" State=RESUME 2>/dev/null || true ;;
  esac
  sleep 1
done
case "$state" in
  idle|mixed|allocated|completing) ;;
  *) die "node $NODE is '$state' after 60 s: $(scontrol show node "$NODE" | grep -i reason) $(tail -5 "$STATE/log/slurmd.log")" ;;
esac
sinfo
say "ready"
