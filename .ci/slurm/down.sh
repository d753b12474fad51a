#!/usr/bin/env bash
# Stop the single-node Slurm of .ci/slurm/up.sh (slurmd, slurmctld, slurmdbd, MariaDB, munged), by their
# pid files. Configuration, accounting database and job state stay; up.sh starts it all again.
set -euo pipefail
stop() {  # stop NAME PIDFILE
  if [[ -s $2 ]] && kill -0 "$(cat "$2")" 2>/dev/null; then
    local pid; pid=$(cat "$2")
    kill "$pid"
    for _ in $(seq 80); do kill -0 "$pid" 2>/dev/null || break; sleep 0.25; done
    echo "down.sh: stopped $1"
  fi
}
stop slurmd /run/slurm/slurmd.pid
stop slurmctld /run/slurm/slurmctld.pid
stop slurmdbd /run/slurm/slurmdbd.pid
stop mariadbd /run/mysqld/mysqld.pid
stop munged /run/munge/munged.pid
