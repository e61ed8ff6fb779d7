#!/usr/bin/env bash
# A single-node SLURM on this host for the cluster tests: slurmctld and slurmd bound to
# localhost, one partition "debug" that oversubscribes its cores, state and logs under
# $SLURM_TEST_DIR (default /tmp/brake-squeal-slurm).  Installs slurm-wlm and munge from
# Debian when they are missing.  Needs root (slurmd runs the jobs as their user).
# Exit 0 when `sinfo` answers; otherwise non-zero with one line on stderr.
set -euo pipefail
DIR=${SLURM_TEST_DIR:-/tmp/brake-squeal-slurm}
fail() { echo "slurm: $*" >&2; exit 1; }
[ "$(id -u)" = 0 ] || fail "needs root to start slurmd"
if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
  command -v apt-get >/dev/null || fail "slurm-wlm and munge are not installed and there is no apt-get"
  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge; } >/dev/null 2>&1 \
    || fail "apt-get install slurm-wlm munge failed"
fi
if sinfo -h >/dev/null 2>&1 && [ -f "$DIR/slurm.conf" ]; then exit 0; fi  # already up
mkdir -p "$DIR"/{state,spool,log} /etc/slurm /etc/munge /run/munge /var/lib/munge /var/log/munge
chmod 700 /etc/munge && chmod 711 /var/lib/munge && chmod 755 /run/munge
[ -s /etc/munge/munge.key ] || { dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none; }
chown -R munge:munge /etc/munge /run/munge /var/lib/munge /var/log/munge 2>/dev/null || true
chmod 400 /etc/munge/munge.key
pgrep -x munged >/dev/null || runuser -u munge -- /usr/sbin/munged || /usr/sbin/munged --force
HOST=$(hostname -s)
CPUS=$(nproc)
MEM=$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1024 ))
cat > "$DIR/slurm.conf" <<CONF
ClusterName=brake-squeal-test
SlurmctldHost=$HOST(127.0.0.1)
SlurmctldPort=6817
SlurmdPort=6818
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$DIR/state
SlurmdSpoolDir=$DIR/spool
SlurmctldPidFile=$DIR/slurmctld.pid
SlurmdPidFile=$DIR/slurmd.pid
SlurmctldLogFile=$DIR/log/slurmctld.log
SlurmdLogFile=$DIR/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/backfill
ReturnToService=2
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SlurmctldTimeout=30
SlurmdTimeout=30
InactiveLimit=0
KillWait=2
MinJobAge=10
NodeName=$HOST NodeAddr=127.0.0.1 CPUs=$CPUS RealMemory=$MEM State=UNKNOWN
PartitionName=debug Nodes=$HOST Default=YES MaxTime=INFINITE State=UP OverSubscribe=FORCE:8
CONF
ln -sf "$DIR/slurm.conf" /etc/slurm/slurm.conf
/usr/sbin/slurmctld -f "$DIR/slurm.conf"
/usr/sbin/slurmd -f "$DIR/slurm.conf"
for _ in $(seq 50); do
  if sinfo -h -o %T 2>/dev/null | grep -qE '^(idle|mixed|allocated)'; then exit 0; fi
  sleep 0.2
done
fail "slurmctld/slurmd did not come up (logs in $DIR/log/)"
