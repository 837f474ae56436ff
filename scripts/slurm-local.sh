#!/usr/bin/env bash
# A single-node Slurm cluster on this machine, for the tests of `csp grid slurm`:
#   bash scripts/slurm-local.sh start    # munged, MariaDB, slurmdbd, slurmctld, slurmd; waits
#                                        # until the node is idle; prints SLURM_CONF=...
#   bash scripts/slurm-local.sh stop     # stops what start started
#   bash scripts/slurm-local.sh status
# Ports: slurmctld $CSP_SLURM_PORT (default 16817), slurmd and slurmdbd the next two, MariaDB
# $CSP_SLURM_DB_PORT (default 13306), all on 127.0.0.1 for this machine's own daemons.
# Everything lives under $CSP_SLURM_STATE (default /tmp/csp-slurm): the configuration, the
# spool and state folders, the accounting database and every daemon's log. Slurm's commands
# find the cluster through SLURM_CONF=$CSP_SLURM_STATE/etc/slurm.conf. Debian 12's Slurm (22.05)
# keeps `sacct`'s records only through slurmdbd, so accounting runs on a private MariaDB bound
# to 127.0.0.1. Processes are tracked through /proc (proctrack/linuxproc) and tasks are not
# bound (task/none): that works in a container without systemd or cgroups. Needs root (slurmd
# starts jobs as their user) and the packages scripts/setup.sh installs. Starting twice is
# harmless: a running daemon is kept.
#
# When a daemon does not start, the script exits non-zero with the end of that daemon's log.
set -euo pipefail

STATE="${CSP_SLURM_STATE:-/tmp/csp-slurm}"
ETC="$STATE/etc"
RUN="$STATE/run"
LOG="$STATE/log"
DB="$STATE/mysql"
DB_PORT="${CSP_SLURM_DB_PORT:-13306}"
CTLD_PORT="${CSP_SLURM_PORT:-16817}"
SLURMD_PORT=$((CTLD_PORT + 1))
DBD_PORT=$((CTLD_PORT + 2))
DB_SOCKET="$RUN/mysqld.sock"
export SLURM_CONF="$ETC/slurm.conf"

fail() {
  # $1: what failed; $2...: logs whose end explains it.
  echo "slurm-local: $1" >&2
  shift
  for f in "$@"; do
    if [ -s "$f" ]; then
      echo "--- last lines of $f:" >&2
      tail -n 25 "$f" >&2
    fi
  done
  exit 1
}

alive() { # $1: pid file
  [ -s "$1" ] && kill -0 "$(cat "$1")" 2>/dev/null
}

wait_for() { # $1: seconds, $2...: command that succeeds when ready
  local n=$(($1 * 5))
  shift
  for _ in $(seq "$n"); do
    if "$@" >/dev/null 2>&1; then return 0; fi
    sleep 0.2
  done
  return 1
}

need() {
  for c in "$@"; do
    command -v "$c" >/dev/null || fail "$c is not installed (bash scripts/setup.sh installs it)"
  done
}

write_config() {
  mkdir -p "$ETC" "$RUN" "$LOG" "$STATE/ctld" "$STATE/spool"
  local host node
  host=$(hostname -s)
  # slurmd -C: this machine's CPUs, sockets, cores, threads and memory, as slurm.conf wants them.
  node=$(slurmd -C | head -n 1)
  [[ "$node" == NodeName=* ]] || fail "slurmd -C did not describe the node: $node"
  cat >"$ETC/slurm.conf" <<EOF
# Written by scripts/slurm-local.sh: a one-node cluster on this machine.
ClusterName=csp
SlurmctldHost=$host(127.0.0.1)
SlurmUser=root
SlurmctldPort=$CTLD_PORT
SlurmdPort=$SLURMD_PORT
AuthType=auth/munge
StateSaveLocation=$STATE/ctld
SlurmdSpoolDir=$STATE/spool
SlurmctldPidFile=$RUN/slurmctld.pid
SlurmdPidFile=$RUN/slurmd.pid
SlurmctldLogFile=$LOG/slurmctld.log
SlurmdLogFile=$LOG/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/slurmdbd
AccountingStorageHost=localhost
AccountingStoragePort=$DBD_PORT
JobCompType=jobcomp/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/backfill
MpiDefault=none
ReturnToService=2
SlurmdTimeout=60
InactiveLimit=0
MinJobAge=300
KillWait=5
$node NodeAddr=127.0.0.1 State=UNKNOWN
PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP
EOF
  cat >"$ETC/slurmdbd.conf" <<EOF
# Written by scripts/slurm-local.sh: accounting for the one-node cluster.
AuthType=auth/munge
DbdHost=localhost
DbdPort=$DBD_PORT
SlurmUser=root
LogFile=$LOG/slurmdbd.log
PidFile=$RUN/slurmdbd.pid
StorageType=accounting_storage/mysql
StorageHost=127.0.0.1
StoragePort=$DB_PORT
StorageUser=slurm
StoragePass=csp-slurm
StorageLoc=slurm_acct_db
EOF
  chmod 600 "$ETC/slurmdbd.conf"
}

start_munge() {
  if munge -n </dev/null 2>/dev/null | unmunge >/dev/null 2>&1; then
    return 0
  fi
  mkdir -p /run/munge /var/log/munge /var/lib/munge
  chown munge:munge /run/munge /var/log/munge /var/lib/munge
  chmod 0755 /run/munge
  [ -s /etc/munge/munge.key ] || fail "/etc/munge/munge.key is missing (reinstall munge)"
  runuser -u munge -- /usr/sbin/munged >"$LOG/munged.out" 2>&1 ||
    fail "munged did not start" "$LOG/munged.out" /var/log/munge/munged.log
  touch "$RUN/munged.ours"
  wait_for 10 bash -c 'munge -n </dev/null | unmunge' ||
    fail "munge does not answer" /var/log/munge/munged.log
}

db() { mariadb --no-defaults --socket="$DB_SOCKET" -u root "$@"; }

start_db() {
  if ! alive "$RUN/mysqld.pid"; then
    if [ ! -d "$DB/mysql" ]; then
      mariadb-install-db --no-defaults --user=root --datadir="$DB" \
        --auth-root-authentication-method=socket >"$LOG/mariadb-install.log" 2>&1 ||
        fail "mariadb-install-db failed" "$LOG/mariadb-install.log"
    fi
    mariadbd --no-defaults --user=root --datadir="$DB" --socket="$DB_SOCKET" \
      --port="$DB_PORT" --bind-address=127.0.0.1 --pid-file="$RUN/mysqld.pid" \
      --log-error="$LOG/mariadb.log" --innodb-buffer-pool-size=32M \
      --skip-name-resolve >/dev/null 2>&1 &
    local pid=$! up=""
    for _ in $(seq 300); do
      if db -e 'SELECT 1' >/dev/null 2>&1; then up=1; break; fi
      kill -0 "$pid" 2>/dev/null || break
      sleep 0.2
    done
    [ -n "$up" ] || fail "MariaDB did not start" "$LOG/mariadb.log"
  fi
  db -e "CREATE USER IF NOT EXISTS 'slurm'@'127.0.0.1' IDENTIFIED BY 'csp-slurm';
         GRANT ALL ON slurm_acct_db.* TO 'slurm'@'127.0.0.1'; FLUSH PRIVILEGES;" ||
    fail "cannot create the accounting user" "$LOG/mariadb.log"
}

start_slurmdbd() {
  if ! alive "$RUN/slurmdbd.pid"; then
    slurmdbd >"$LOG/slurmdbd.out" 2>&1 || fail "slurmdbd did not start" "$LOG/slurmdbd.out" "$LOG/slurmdbd.log"
  fi
  wait_for 30 sacctmgr -n show cluster ||
    fail "slurmdbd does not answer" "$LOG/slurmdbd.out" "$LOG/slurmdbd.log"
  if ! sacctmgr -n -P show cluster format=cluster | grep -qx csp; then
    sacctmgr -i add cluster csp >"$LOG/sacctmgr.out" 2>&1 ||
      fail "sacctmgr add cluster failed" "$LOG/sacctmgr.out" "$LOG/slurmdbd.log"
  fi
}

start_slurmctld() {
  if ! alive "$RUN/slurmctld.pid"; then
    slurmctld >"$LOG/slurmctld.out" 2>&1 ||
      fail "slurmctld did not start" "$LOG/slurmctld.out" "$LOG/slurmctld.log"
  fi
  wait_for 30 scontrol ping || fail "slurmctld does not answer" "$LOG/slurmctld.out" "$LOG/slurmctld.log"
}

start_slurmd() {
  if ! alive "$RUN/slurmd.pid"; then
    slurmd -N "$(hostname -s)" >"$LOG/slurmd.out" 2>&1 ||
      fail "slurmd did not start" "$LOG/slurmd.out" "$LOG/slurmd.log"
  fi
  local state=""
  for _ in $(seq 150); do
    state=$(sinfo -h -N -o '%T' 2>/dev/null | head -n 1)
    case "$state" in
      idle | mixed | allocated) return 0 ;;
      down* | drain* | fail*)
        scontrol update nodename="$(hostname -s)" state=resume >/dev/null 2>&1 || true
        ;;
    esac
    sleep 0.2
  done
  fail "the node did not become idle (state: ${state:-none})" "$LOG/slurmd.out" "$LOG/slurmd.log" "$LOG/slurmctld.log"
}

stop_pid() { # $1: pid file, $2: name
  if alive "$1"; then
    local pid
    pid=$(cat "$1")
    kill "$pid" 2>/dev/null || true
    for _ in $(seq 100); do
      kill -0 "$pid" 2>/dev/null || break
      sleep 0.1
    done
    if kill -0 "$pid" 2>/dev/null; then
      echo "slurm-local: $2 ($pid) did not stop; killing it" >&2
      kill -9 "$pid" 2>/dev/null || true
    fi
  fi
  rm -f "$1"
}

case "${1:-}" in
  start)
    [ "$(id -u)" -eq 0 ] || fail "needs root (slurmd runs jobs as their user)"
    need slurmctld slurmd slurmdbd munged mariadbd mariadb-install-db sbatch sacct
    write_config
    start_munge
    start_db
    start_slurmdbd
    start_slurmctld
    start_slurmd
    echo "slurm-local: node $(hostname -s) is $(sinfo -h -N -o '%T' | head -n 1); $(sinfo -V)"
    echo "SLURM_CONF=$SLURM_CONF"
    ;;
  stop)
    if [ -f "$SLURM_CONF" ]; then
      scancel --quiet --full --user="$(id -un)" 2>/dev/null || true
    fi
    stop_pid "$RUN/slurmd.pid" slurmd
    stop_pid "$RUN/slurmctld.pid" slurmctld
    stop_pid "$RUN/slurmdbd.pid" slurmdbd
    stop_pid "$RUN/mysqld.pid" mariadbd
    if [ -f "$RUN/munged.ours" ]; then
      stop_pid /run/munge/munged.pid munged
      rm -f "$RUN/munged.ours"
    fi
    echo "slurm-local: stopped"
    ;;
  status)
    for d in slurmd slurmctld slurmdbd mysqld; do
      if alive "$RUN/$d.pid"; then echo "$d: running ($(cat "$RUN/$d.pid"))"; else echo "$d: stopped"; fi
    done
    if [ -f "$SLURM_CONF" ] && alive "$RUN/slurmctld.pid"; then sinfo; fi
    ;;
  *)
    echo "usage: bash scripts/slurm-local.sh start|stop|status" >&2
    exit 2
    ;;
esac
