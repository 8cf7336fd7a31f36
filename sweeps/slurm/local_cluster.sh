#!/usr/bin/env bash
# A two-node SLURM cluster on this machine, with accounting, for trying the SLURM path and for the
# tests marked `slurm` (Debian's slurm-wlm, munge, slurmdbd and MariaDB; needs root).
#
#   sweeps/slurm/local_cluster.sh up       install what is missing, start the daemons, wait until both nodes are idle
#   eval "$(sweeps/slurm/local_cluster.sh env)"   point sbatch, squeue, sacct, scontrol and submitit at it
#   sweeps/slurm/local_cluster.sh status   the daemons, the nodes and the queue
#   sweeps/slurm/local_cluster.sh down     cancel the queue's jobs, stop the daemons it started (their pid files),
#                                          restore /etc/hosts
#
# Everything (configuration, munge key and socket, database, spool, logs, pid files) lives under
# $RNNPOSE_SLURM_DIR (default /tmp/rnnpose-slurm); ports from $RNNPOSE_SLURM_PORT (default 16817) on.
# Outside that folder, and removed by `down`: one line of /etc/hosts naming the nodes n1 and n2
# (127.0.0.1), and, where no munged runs there, a link from munge's default socket
# (/run/munge/munge.socket.2) to this cluster's (sacctmgr and sacct ignore AuthInfo's socket when
# they talk to slurmdbd). Cluster name: rnnpose-local (the tests submit only to it).
set -euo pipefail

DIR=${RNNPOSE_SLURM_DIR:-/tmp/rnnpose-slurm}
PORT=${RNNPOSE_SLURM_PORT:-16817}
CLUSTER=rnnpose-local
NODES=(n1 n2)
HOSTS_MARK="# rnnpose-local SLURM nodes"
CTLD_PORT=$PORT
DBD_PORT=$((PORT + 1))
DB_PORT=$((PORT + 2))
NODE_PORT0=$((PORT + 3))
PACKAGES=(slurm-wlm slurmdbd munge mariadb-server)
CONF=$DIR/etc/slurm.conf
MUNGE_SOCKET=$DIR/munge/munge.socket
DEFAULT_SOCKET=/run/munge/munge.socket.2
DB_SOCKET=$DIR/mysql/mysqld.sock

die() { echo "local_cluster.sh: $*" >&2; exit 1; }

env_lines() {
    echo "export SLURM_CONF=$CONF"
    echo "export RNNPOSE_SLURM_DIR=$DIR"
}

need_root_debian() {
    [[ $(id -u) == 0 ]] || die "'up' needs root (it installs packages and runs the daemons as root)"
    [[ -f /etc/debian_version ]] || die "'up' needs Debian (or a derivative): it installs ${PACKAGES[*]} with apt-get"
}

install_missing() {
    local missing=()
    for package in "${PACKAGES[@]}"; do
        dpkg-query -W -f='${Status}' "$package" 2>/dev/null | grep -q "install ok installed" || missing+=("$package")
    done
    [[ ${#missing[@]} == 0 ]] && return
    echo "installing ${missing[*]}"
    # No service of these packages is started by the installation (the cluster's daemons are ours).
    local policy=/usr/sbin/policy-rc.d added_policy=
    if [[ ! -e $policy ]]; then
        printf '#!/bin/sh\nexit 101\n' >"$policy" && chmod 755 "$policy" && added_policy=1
    fi
    export DEBIAN_FRONTEND=noninteractive
    apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null ||
        { apt-get update -qq && apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null; }
    [[ -n $added_policy ]] && rm -f "$policy"
    return 0
}

write_configs() {
    mkdir -p "$DIR"/{etc,munge,mysql,state,log,run} "$DIR"/spool/slurmd-{n1,n2}
    chmod 700 "$DIR/munge"
    local host; host=$(hostname -s)
    cat >"$CONF" <<CONF
# Written by sweeps/slurm/local_cluster.sh: two nodes on 127.0.0.1, one port each.
ClusterName=$CLUSTER
SlurmctldHost=$host(127.0.0.1)
SlurmctldPort=$CTLD_PORT
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
# cred_expire: a requeued job may start again after it (default 120 s)
AuthInfo=socket=$MUNGE_SOCKET,cred_expire=10
CredType=cred/munge
StateSaveLocation=$DIR/state
SlurmdSpoolDir=$DIR/spool/slurmd-%n
SlurmctldPidFile=$DIR/run/slurmctld.pid
SlurmdPidFile=$DIR/run/slurmd-%n.pid
SlurmctldLogFile=$DIR/log/slurmctld.log
SlurmdLogFile=$DIR/log/slurmd-%n.log
PlugStackConfig=$DIR/etc/plugstack.conf
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
SwitchType=switch/none
ReturnToService=2
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SlurmdParameters=config_overrides
AccountingStorageType=accounting_storage/slurmdbd
AccountingStorageHost=localhost
AccountingStoragePort=$DBD_PORT
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
KillWait=30
MinJobAge=600
InactiveLimit=0
NodeName=n1 NodeAddr=127.0.0.1 NodeHostname=$host Port=$NODE_PORT0 CPUs=2 RealMemory=8192 State=UNKNOWN
NodeName=n2 NodeAddr=127.0.0.1 NodeHostname=$host Port=$((NODE_PORT0 + 1)) CPUs=2 RealMemory=8192 State=UNKNOWN
PartitionName=debug Nodes=n1,n2 Default=YES MaxTime=INFINITE State=UP
CONF
    : >"$DIR/etc/plugstack.conf"
    local password_file=$DIR/etc/db_password
    [[ -s $password_file ]] || (umask 077; head -c 18 /dev/urandom | base64 | tr -d '/+=' >"$password_file")
    (umask 077; cat >"$DIR/etc/slurmdbd.conf" <<CONF
AuthType=auth/munge
AuthInfo=socket=$MUNGE_SOCKET
DbdHost=localhost
DbdPort=$DBD_PORT
SlurmUser=root
PidFile=$DIR/run/slurmdbd.pid
LogFile=$DIR/log/slurmdbd.log
StorageType=accounting_storage/mysql
StorageHost=127.0.0.1
StoragePort=$DB_PORT
StorageUser=slurm
StoragePass=$(cat "$password_file")
StorageLoc=rnnpose_slurm_acct
CONF
    )
}

running() { [[ -s $1 ]] && kill -0 "$(cat "$1")" 2>/dev/null; }

wait_for() {  # wait_for SECONDS WHAT COMMAND...: until COMMAND succeeds, at most SECONDS of wall time
    local limit=$1 what=$2 end=$((SECONDS + $1)); shift 2
    while ((SECONDS < end)); do
        if [[ $(type -t "$1") == function ]]; then "$@"; else timeout 10 "$@"; fi >/dev/null 2>&1 && return 0
        sleep 0.5
    done
    die "$what did not come up in ${limit} s (logs: $DIR/log/)"
}

start_munge() {
    [[ -s $DIR/munge/munge.key ]] || (umask 077; head -c 1024 /dev/urandom >"$DIR/munge/munge.key")
    running "$DIR/run/munged.pid" && return
    munged --force --key-file="$DIR/munge/munge.key" --socket="$MUNGE_SOCKET" --pid-file="$DIR/run/munged.pid" \
        --log-file="$DIR/log/munged.log" --seed-file="$DIR/munge/munged.seed"
    wait_for 20 munged munge --socket="$MUNGE_SOCKET" -n
    if [[ ! -e $DEFAULT_SOCKET ]]; then
        [[ -d ${DEFAULT_SOCKET%/*} ]] || { mkdir -p "${DEFAULT_SOCKET%/*}" && echo "${DEFAULT_SOCKET%/*}" >>"$DIR/run/added"; }
        ln -s "$MUNGE_SOCKET" "$DEFAULT_SOCKET" && echo "$DEFAULT_SOCKET" >>"$DIR/run/added"
    fi
}

remove_added() {  # the munge link (and its folder) that start_munge added, newest first
    [[ -s $DIR/run/added ]] || return 0
    tac "$DIR/run/added" | while read -r path; do
        if [[ -L $path ]]; then rm -f "$path"; elif [[ -d $path ]]; then rmdir "$path" 2>/dev/null || true; fi
    done
    rm -f "$DIR/run/added"
}

start_mariadb() {
    if [[ ! -d $DIR/mysql/data/mysql ]]; then
        mariadb-install-db --no-defaults --datadir="$DIR/mysql/data" --user=root --skip-test-db \
            --auth-root-authentication-method=socket >"$DIR/log/mariadb-install.log" 2>&1
    fi
    if ! running "$DIR/run/mariadb.pid"; then
        setsid mariadbd --no-defaults --datadir="$DIR/mysql/data" --socket="$DB_SOCKET" --pid-file="$DIR/run/mariadb.pid" \
            --port="$DB_PORT" --bind-address=127.0.0.1 --skip-name-resolve --user=root \
            --log-error="$DIR/log/mariadb.log" --innodb-buffer-pool-size=64M </dev/null >/dev/null 2>&1 &
        wait_for 60 mariadb mariadb --no-defaults --socket="$DB_SOCKET" -u root -e "SELECT 1"
    fi
    mariadb --no-defaults --socket="$DB_SOCKET" -u root <<SQL
CREATE USER IF NOT EXISTS 'slurm'@'127.0.0.1' IDENTIFIED BY '$(cat "$DIR/etc/db_password")';
GRANT ALL ON rnnpose_slurm_acct.* TO 'slurm'@'127.0.0.1';
SQL
}

start_slurm() {
    export SLURM_CONF=$CONF
    if ! running "$DIR/run/slurmdbd.pid"; then
        slurmdbd
        wait_for 60 slurmdbd sacctmgr -n list cluster
    fi
    sacctmgr -i -Q add cluster "$CLUSTER" >/dev/null 2>&1 || true
    running "$DIR/run/slurmctld.pid" || slurmctld
    for node in "${NODES[@]}"; do
        running "$DIR/run/slurmd-$node.pid" || slurmd -N "$node"
    done
}

nodes_idle() {
    [[ $(timeout 10 sinfo -h -N -o "%N %t" | grep -c " idle$") == "${#NODES[@]}" ]]
}

add_hosts() {  # the node names resolve (Lightning's SLURMEnvironment reads MASTER_ADDR from the node list)
    grep -qF "$HOSTS_MARK" /etc/hosts || echo "127.0.0.1 ${NODES[*]} $HOSTS_MARK" >>/etc/hosts
}

remove_hosts() {
    if grep -qF "$HOSTS_MARK" /etc/hosts; then
        # In place (not a new file): /etc/hosts keeps its inode, owner and mode.
        local kept; kept=$(grep -vF "$HOSTS_MARK" /etc/hosts)
        printf '%s\n' "$kept" >/etc/hosts
    fi
}

up() {
    local start=$SECONDS
    need_root_debian
    install_missing
    write_configs
    add_hosts
    start_munge
    start_mariadb
    start_slurm
    wait_for 120 "the nodes (idle)" nodes_idle
    wait_for 60 sacct sacct -n -X
    echo "SLURM cluster $CLUSTER up: nodes ${NODES[*]} idle, sacct answering ($((SECONDS - start)) s); state in $DIR"
    echo "point the SLURM commands at it with: eval \"\$($0 env)\""
}

stop_pid() {  # stop_pid NAME PIDFILE: SIGTERM, then SIGKILL after 20 s
    local name=$1 file=$2 pid
    [[ -s $file ]] || return 0
    pid=$(cat "$file")
    if kill -0 "$pid" 2>/dev/null; then
        kill "$pid"
        for ((i = 0; i < 40; i++)); do kill -0 "$pid" 2>/dev/null || break; sleep 0.5; done
        kill -0 "$pid" 2>/dev/null && kill -9 "$pid"
        echo "stopped $name ($pid)"
    fi
    rm -f "$file"
}

cancel_jobs() {  # the cluster's jobs, cancelled and waited for: no job's processes outlive its daemons
    running "$DIR/run/slurmctld.pid" || return 0
    local jobs
    jobs=$(timeout 30 squeue -h -o %A 2>/dev/null | sort -u | tr '\n' ' ') || return 0
    [[ -n ${jobs// /} ]] || return 0
    timeout 30 scancel $jobs || true
    for ((i = 0; i < 120; i++)); do [[ -z $(timeout 10 squeue -h -o %A 2>/dev/null) ]] && break; sleep 0.5; done
    echo "cancelled the jobs in the queue: $jobs"
}

down() {
    export SLURM_CONF=$CONF
    cancel_jobs
    for node in "${NODES[@]}"; do stop_pid "slurmd $node" "$DIR/run/slurmd-$node.pid"; done
    stop_pid slurmctld "$DIR/run/slurmctld.pid"
    stop_pid slurmdbd "$DIR/run/slurmdbd.pid"
    stop_pid mariadbd "$DIR/run/mariadb.pid"
    stop_pid munged "$DIR/run/munged.pid"
    remove_added
    [[ $(id -u) == 0 ]] && remove_hosts
    echo "SLURM cluster $CLUSTER down (state kept in $DIR; remove it for a fresh cluster)"
}

status() {
    export SLURM_CONF=$CONF
    local name file
    for name in munged mariadb slurmdbd slurmctld slurmd-n1 slurmd-n2; do
        file=$DIR/run/$name.pid
        if running "$file"; then echo "$name: running ($(cat "$file"))"; else echo "$name: stopped"; fi
    done
    if running "$DIR/run/slurmctld.pid"; then
        sinfo -N -o "%N %t %c %m"
        squeue
    fi
}

case ${1:-} in
    up) up ;;
    down) down ;;
    status) status ;;
    env) env_lines ;;
    *) echo "usage: $0 up|down|status|env" >&2; exit 2 ;;
esac
