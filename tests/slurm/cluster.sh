#!/usr/bin/env bash
# A throw-away single-host Slurm for tests/slurm.rs: munged, slurmctld and slurmd as root, with
# every key, configuration, socket, pid file, spool and log inside one state folder.
#
#   tests/slurm/cluster.sh start STATE_DIR   # installs slurm-wlm/munge if missing, starts, waits until idle
#   tests/slurm/cluster.sh stop STATE_DIR    # cancels the cluster's jobs, ends the daemons it started (by PID)
#
# After `start`, point Slurm's commands at it with `SLURM_CONF=STATE_DIR/slurm.conf` (the file
# STATE_DIR/env says so). Nothing outside STATE_DIR is written, except by apt-get when it installs.
# For a container without systemd or cgroups: proctrack/linuxproc, task/none, no accounting, no
# cgroup.conf (nothing loads a cgroup plugin). Requeued jobs start again after ~10 s (cred_expire,
# sched_interval), not Slurm's default 2 minutes. The one node declares more CPUs than the host
# has (SlurmdParameters=config_overrides) and its partition shares CPUs between jobs
# (OverSubscribe=FORCE:4), so a coordinator and several workers run at once on a 2-core machine,
# `--exclusive` jobs included.
#
# Exit status of `start`: 0 up; 3 Slurm or munge missing and not installable (no network); other:
# an error (the logs are printed).
set -euo pipefail

usage() {
    echo "usage: $0 start|stop STATE_DIR" >&2
    exit 2
}
[ $# -eq 2 ] || usage
cmd=$1
mkdir -p "$2"
state=$(cd "$2" && pwd)
conf=$state/slurm.conf

# A free TCP port on this host (the kernel picks it; there is a small race until the daemon binds).
free_port() {
    python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}

# Ends the processes whose PIDs are in the files "$@" (each, if it is still the one we started:
# its command line names the state folder): SIGTERM to all, then, after 10 s, SIGKILL to any left.
end_pids() {
    local file pid pids=()
    for file in "$@"; do
        [ -f "$file" ] || continue
        pid=$(cat "$file")
        if [ -n "$pid" ] && [ -r "/proc/$pid/cmdline" ] && tr '\0' ' ' <"/proc/$pid/cmdline" | grep -qF "$state"; then
            kill -TERM "$pid" 2>/dev/null || true
            pids+=("$pid")
        fi
        rm -f "$file"
    done
    for _ in $(seq 100); do
        local left=0
        for pid in "${pids[@]}"; do
            [ -d "/proc/$pid" ] && left=1
        done
        [ "$left" -eq 0 ] && return 0
        sleep 0.1
    done
    for pid in "${pids[@]}"; do
        [ -d "/proc/$pid" ] && kill -KILL "$pid" 2>/dev/null || true
    done
}

dump_logs() {
    for f in "$state"/log/*.log; do
        [ -f "$f" ] || continue
        echo "==== $f" >&2
        tail -n 40 "$f" >&2
    done
}

install_if_missing() {
    if command -v sbatch >/dev/null && command -v slurmctld >/dev/null && command -v slurmd >/dev/null \
        && command -v munged >/dev/null; then
        return 0
    fi
    echo "Slurm or munge is missing: installing slurm-wlm and munge with apt-get" >&2
    export DEBIAN_FRONTEND=noninteractive
    # The packages' scripts must not start system daemons of their own (there is no systemd, but
    # invoke-rc.d would run their init scripts): a policy-rc.d that denies, for the install only.
    local policy=/usr/sbin/policy-rc.d ours=""
    if [ ! -e "$policy" ] && [ -w /usr/sbin ]; then
        printf '#!/bin/sh\nexit 101\n' >"$policy" && chmod 0755 "$policy" && ours=1
    fi
    local ok=1
    { apt-get update -q && apt-get install -y -q --no-install-recommends slurm-wlm munge; } >"$state/apt.log" 2>&1 || ok=""
    [ -z "$ours" ] || rm -f "$policy"
    if [ -z "$ok" ]; then
        tail -n 20 "$state/apt.log" >&2
        echo "apt-get could not install slurm-wlm and munge" >&2
        exit 3
    fi
}

start() {
    install_if_missing
    local host ctld_port d_port
    host=$(hostname -s)
    mkdir -p "$state"/{munge,ctld,spool,log,run}
    chmod 0700 "$state/munge"

    # munge: a fresh key, a socket of our own.
    if [ ! -f "$state/munge/munge.key" ]; then
        dd if=/dev/urandom of="$state/munge/munge.key" bs=1024 count=1 status=none
    fi
    chmod 0400 "$state/munge/munge.key"
    if [ ! -S "$state/munge/munge.socket" ]; then
        munged --foreground --force \
            --socket="$state/munge/munge.socket" --key-file="$state/munge/munge.key" \
            --pid-file="$state/munge/munged.pid" --seed-file="$state/munge/munged.seed" \
            --log-file="$state/log/munged.log" </dev/null >>"$state/log/munged.out" 2>&1 &
        echo $! >"$state/run/munged.pid"
        for _ in $(seq 100); do
            [ -S "$state/munge/munge.socket" ] && break
            sleep 0.1
        done
        [ -S "$state/munge/munge.socket" ] || { dump_logs; echo "munged did not start" >&2; exit 1; }
    fi

    if [ ! -f "$conf" ]; then
        ctld_port=$(free_port)
        d_port=$(free_port)
        : >"$state/plugstack.conf"
        cat >"$conf" <<EOF
# Written by tests/slurm/cluster.sh: a one-node cluster inside $state.
ClusterName=hugs-test
SlurmctldHost=$host(127.0.0.1)
SlurmctldPort=$ctld_port
SlurmdPort=$d_port
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$state/munge/munge.socket,cred_expire=10
StateSaveLocation=$state/ctld
SlurmdSpoolDir=$state/spool
SlurmctldPidFile=$state/run/slurmctld.pidfile
SlurmdPidFile=$state/run/slurmd.pidfile
SlurmctldLogFile=$state/log/slurmctld.log
SlurmdLogFile=$state/log/slurmd.log
PlugStackConfig=$state/plugstack.conf
MailProg=/bin/true
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MpiDefault=none
SwitchType=switch/none
SchedulerType=sched/builtin
SchedulerParameters=sched_interval=2
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
ReturnToService=2
SlurmdParameters=config_overrides
KillWait=5
MinJobAge=600
InactiveLimit=0
SlurmctldTimeout=30
SlurmdTimeout=60
NodeName=$host NodeAddr=127.0.0.1 CPUs=8 RealMemory=1024 State=UNKNOWN
PartitionName=test Nodes=$host Default=YES MaxTime=INFINITE State=UP OverSubscribe=FORCE:4
EOF
        echo "export SLURM_CONF=$conf" >"$state/env"
    fi
    export SLURM_CONF=$conf

    if [ ! -f "$state/run/slurmctld.pid" ]; then
        # -D: in the foreground, so the PID we record is the daemon's.
        slurmctld -D -f "$conf" </dev/null >>"$state/log/slurmctld.out" 2>&1 &
        echo $! >"$state/run/slurmctld.pid"
    fi
    if [ ! -f "$state/run/slurmd.pid" ]; then
        slurmd -D -f "$conf" -N "$host" </dev/null >>"$state/log/slurmd.out" 2>&1 &
        echo $! >"$state/run/slurmd.pid"
    fi

    # Up when the node is idle (60 s at most).
    local t0 s=""
    t0=$(date +%s)
    while [ $(($(date +%s) - t0)) -lt 60 ]; do
        s=$(sinfo -h -N -n "$host" -o '%T' 2>/dev/null || true)
        [ "$s" = idle ] && { echo "slurm up: SLURM_CONF=$conf, node $host idle" >&2; return 0; }
        for d in slurmctld slurmd munged; do
            p=$(cat "$state/run/$d.pid")
            [ -d "/proc/$p" ] || { dump_logs; echo "$d exited" >&2; exit 1; }
        done
        sleep 0.5
    done
    dump_logs
    echo "the node did not become idle in 60 s (state: ${s:-none})" >&2
    exit 1
}

stop() {
    if [ -f "$conf" ] && [ -f "$state/run/slurmctld.pid" ]; then
        export SLURM_CONF=$conf
        # The jobs first, so that slurmd ends their processes; bounded.
        scancel --quiet --user="$(id -un)" 2>/dev/null || true
        for _ in $(seq 60); do
            [ -z "$(squeue -h -o %i 2>/dev/null)" ] && break
            sleep 0.5
        done
    fi
    end_pids "$state/run/slurmd.pid" "$state/run/slurmctld.pid"
    end_pids "$state/run/munged.pid"
    rm -f "$state/munge/munge.socket" "$state/munge/munge.socket.lock"
}

case "$cmd" in
start) start ;;
stop) stop ;;
*) usage ;;
esac
