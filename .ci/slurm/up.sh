#!/usr/bin/env bash
# A single-node Slurm on this machine (Debian/Ubuntu packages, daemons started by hand: no systemd needed,
# e.g. in a container), with accounting (slurmdbd + MariaDB) so that sacct works — what the cluster tests
# (`pytest -m slurm`) and the README's cluster commands run against.
#
#   bash .ci/slurm/up.sh            # as root; idempotent (a second run checks and leaves it running)
#   bash .ci/slurm/down.sh          # stops the daemons again
#
# The node is sized from the machine (CPUs = nproc, RealMemory = 90 % of MemTotal); one partition `debug`
# (default, no time limit). Daemons run as root (SlurmUser=root), state and logs under /var/spool/slurm*
# and /var/log/slurm. Set SLURM_UP_INSTALL=0 to skip the apt-get install (packages already present).
set -euo pipefail
[[ $(id -u) == 0 ]] || { echo "up.sh: run as root (it writes /etc/slurm and starts daemons)" >&2; exit 1; }

CLUSTER=morphnet
HOST=$(hostname -s)
CPUS=$(nproc)
MEM_MB=$(( $(awk '/^MemTotal/{print $2}' /proc/meminfo) * 9 / 10 / 1024 ))
ETC=/etc/slurm
LOG=/var/log/slurm

say() { echo "up.sh: $*"; }
alive() { [[ -s $1 ]] && kill -0 "$(cat "$1")" 2>/dev/null; }
wait_for() {  # wait_for SECONDS DESCRIPTION COMMAND...
  local t=$1 what=$2; shift 2
  for _ in $(seq $((t * 4))); do "$@" >/dev/null 2>&1 && return 0; sleep 0.25; done
  echo "up.sh: $what did not come up within ${t}s (logs in $LOG)" >&2; exit 1
}

if [[ ${SLURM_UP_INSTALL:-1} == 1 ]] && ! command -v slurmctld >/dev/null; then
  say "installing slurm-wlm, slurmdbd, munge, mariadb-server"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm slurmdbd munge mariadb-server >/dev/null
fi

mkdir -p "$ETC" "$LOG" /var/spool/slurmctld /var/spool/slurmd /run/slurm /run/munge /run/mysqld

# --- munge: the key the daemons and the clients authenticate with
if [[ ! -s /etc/munge/munge.key ]]; then
  dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
fi
chown -R munge:munge /etc/munge /run/munge /var/lib/munge /var/log/munge 2>/dev/null || true
chmod 0700 /etc/munge && chmod 0400 /etc/munge/munge.key
if ! alive /run/munge/munged.pid; then
  say "starting munged"
  runuser -u munge -- /usr/sbin/munged --pid-file=/run/munge/munged.pid
fi
wait_for 10 munged munge -n

# --- MariaDB: the accounting database
chown mysql:mysql /run/mysqld
if [[ ! -d /var/lib/mysql/mysql ]]; then
  mariadb-install-db --user=mysql --datadir=/var/lib/mysql >/dev/null
fi
if ! alive /run/mysqld/mysqld.pid; then
  say "starting mariadbd"
  setsid nohup /usr/sbin/mariadbd --user=mysql --pid-file=/run/mysqld/mysqld.pid \
    --socket=/run/mysqld/mysqld.sock --bind-address=127.0.0.1 >"$LOG/mariadb.log" 2>&1 < /dev/null &
fi
wait_for 60 mariadbd mariadb -e "select 1"
mariadb -e "CREATE DATABASE IF NOT EXISTS slurm_acct_db;
  CREATE USER IF NOT EXISTS 'slurm'@'localhost' IDENTIFIED BY 'slurm';
  GRANT ALL ON slurm_acct_db.* TO 'slurm'@'localhost'; FLUSH PRIVILEGES;"

# --- configuration (rewritten on every run; a changed file restarts its daemon below)
changed=()
put() {  # put FILE MODE < content
  local tmp; tmp=$(mktemp)
  cat >"$tmp"
  if ! cmp -s "$tmp" "$1"; then mv "$tmp" "$1"; changed+=("$1"); else rm -f "$tmp"; fi
  chmod "$2" "$1"
}
put "$ETC/slurmdbd.conf" 600 <<EOF
# written by morphnet .ci/slurm/up.sh
AuthType=auth/munge
DbdHost=localhost
SlurmUser=root
PidFile=/run/slurm/slurmdbd.pid
LogFile=$LOG/slurmdbd.log
StorageType=accounting_storage/mysql
StorageHost=localhost
StorageUser=slurm
StoragePass=slurm
StorageLoc=slurm_acct_db
EOF
put "$ETC/slurm.conf" 644 <<EOF
# written by morphnet .ci/slurm/up.sh: one node ($CPUS CPUs, $MEM_MB MB), one partition
ClusterName=$CLUSTER
SlurmctldHost=$HOST
SlurmUser=root
AuthType=auth/munge
MpiDefault=none
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
ReturnToService=2
SlurmctldPidFile=/run/slurm/slurmctld.pid
SlurmdPidFile=/run/slurm/slurmd.pid
SlurmdSpoolDir=/var/spool/slurmd
StateSaveLocation=/var/spool/slurmctld
SlurmctldLogFile=$LOG/slurmctld.log
SlurmdLogFile=$LOG/slurmd.log
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU_Memory
DefMemPerCPU=1024
JobRequeue=1
KillWait=10
MinJobAge=300
AccountingStorageType=accounting_storage/slurmdbd
AccountingStorageHost=localhost
JobAcctGatherType=jobacct_gather/linux
JobAcctGatherFrequency=30
JobCompType=jobcomp/none
NodeName=$HOST CPUs=$CPUS RealMemory=$MEM_MB State=UNKNOWN
PartitionName=debug Nodes=$HOST Default=YES MaxTime=INFINITE State=UP
EOF
rm -f "$ETC/cgroup.conf"  # none: slurmd autodetects (proctrack/linuxproc and task/none use no cgroups)

restart() {  # restart PIDFILE (stop it if the config changed)
  if [[ ${#changed[@]} -gt 0 ]] && alive "$1"; then kill "$(cat "$1")"; sleep 2; fi
}
restart /run/slurm/slurmdbd.pid
if ! alive /run/slurm/slurmdbd.pid; then say "starting slurmdbd"; /usr/sbin/slurmdbd; fi
wait_for 30 slurmdbd sacctmgr -n list cluster
if ! sacctmgr -n -P list cluster format=cluster | grep -qx "$CLUSTER"; then
  sacctmgr -i add cluster "$CLUSTER" >/dev/null
fi
restart /run/slurm/slurmctld.pid
if ! alive /run/slurm/slurmctld.pid; then say "starting slurmctld"; /usr/sbin/slurmctld; fi
wait_for 30 slurmctld scontrol ping
restart /run/slurm/slurmd.pid
if ! alive /run/slurm/slurmd.pid; then say "starting slurmd"; /usr/sbin/slurmd; fi
wait_for 30 "the node" bash -c "sinfo -h -N -o %t | grep -qE '^(idle|mix|alloc)'"
scontrol update nodename="$HOST" state=resume >/dev/null 2>&1 || true
say "up: $(sinfo -h -o '%P %D node(s) %c CPUs %m MB %T')"
wait_for 30 "accounting (sacct)" sacct -n -X -S now-1minute
say "accounting: sacct works (cluster $CLUSTER); run the cluster tests with: python -m pytest -m slurm"
