#!/usr/bin/env bash
# Start a local multi-process Ray cluster on this machine: one head node + N worker nodes, each a separate
# raylet started with `ray start`, all under a PRIVATE temp dir (never /tmp/ray: every plain `ray.init()` on the
# machine would silently join a cluster started there).
#
#   cluster/start-local.sh [--workers N] [--num-cpus C] [--temp-dir DIR] [--port P] [--dashboard-port P]
#                          [--client-port P] [--node-ip IP] [--dashboard | --no-dashboard]
#
# Environment (flags win): RMA3C_RAY_TMP (default /tmp/rma3c-ray-$UID), RMA3C_RAY_WORKERS (1), RMA3C_RAY_CPUS (1,
# per node), RMA3C_RAY_PORT (GCS port, 6379; 0 = any free port), RMA3C_RAY_DASHBOARD_PORT (8265),
# RMA3C_RAY_CLIENT_PORT (the ray:// port; unset: Ray's default, 10001 when ray[client] is installed),
# RMA3C_RAY_NODE_IP (default: Ray picks this machine's IP; it maps 127.0.0.1 to it too), RAY (the ray
# executable). The Ray dashboard (on when ray[default] is installed; --dashboard: required) binds 127.0.0.1.
#
# Token authentication stays ON (RAY_AUTH_MODE=token): the token is RAY_AUTH_TOKEN or the file RAY_AUTH_TOKEN_PATH
# if you set one, else a fresh random token in DIR/auth_token (mode 600). Every node and every driver needs it:
# the script writes DIR/cluster.env (RAY_ADDRESS, RAY_AUTH_MODE, RAY_AUTH_TOKEN_PATH); `source` it before
# `rma3c-ray sweep ... --address <addr>`. Stop with cluster/stop-local.sh (same --temp-dir / RMA3C_RAY_TMP).
set -euo pipefail

here=$(cd "$(dirname "$0")" && pwd)
repo=$(dirname "$here")

WORKERS=${RMA3C_RAY_WORKERS:-1}
CPUS=${RMA3C_RAY_CPUS:-1}
TMPD=${RMA3C_RAY_TMP:-/tmp/rma3c-ray-$(id -u)}
PORT=${RMA3C_RAY_PORT:-6379}
DASH_PORT=${RMA3C_RAY_DASHBOARD_PORT:-8265}
CLIENT_PORT=${RMA3C_RAY_CLIENT_PORT:-}
NODE_IP=${RMA3C_RAY_NODE_IP:-}
DASHBOARD=auto

die() { echo "start-local.sh: error: $*" >&2; exit 2; }
need_value() { [ $# -ge 2 ] && [ -n "$2" ] || die "$1 needs a value"; }

while [ $# -gt 0 ]; do
  case "$1" in
    --workers) need_value "$@"; WORKERS=$2; shift 2 ;;
    --workers=*) WORKERS=${1#*=}; shift ;;
    --num-cpus) need_value "$@"; CPUS=$2; shift 2 ;;
    --num-cpus=*) CPUS=${1#*=}; shift ;;
    --temp-dir) need_value "$@"; TMPD=$2; shift 2 ;;
    --temp-dir=*) TMPD=${1#*=}; shift ;;
    --port) need_value "$@"; PORT=$2; shift 2 ;;
    --port=*) PORT=${1#*=}; shift ;;
    --dashboard-port) need_value "$@"; DASH_PORT=$2; shift 2 ;;
    --dashboard-port=*) DASH_PORT=${1#*=}; shift ;;
    --client-port) need_value "$@"; CLIENT_PORT=$2; shift 2 ;;
    --client-port=*) CLIENT_PORT=${1#*=}; shift ;;
    --node-ip) need_value "$@"; NODE_IP=$2; shift 2 ;;
    --node-ip=*) NODE_IP=${1#*=}; shift ;;
    --no-dashboard) DASHBOARD=false; shift ;;
    --dashboard) DASHBOARD=true; shift ;;
    -h|--help) awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; exit 0 ;;
    *) die "unknown argument $1 (see --help)" ;;
  esac
done

is_uint() { case "$1" in ''|*[!0-9]*) return 1 ;; *) return 0 ;; esac; }
is_uint "$WORKERS" || die "--workers must be a non-negative integer, got '$WORKERS'"
is_uint "$CPUS" && [ "$CPUS" -ge 1 ] || die "--num-cpus must be a positive integer, got '$CPUS'"
for p in "$PORT" "$DASH_PORT" ${CLIENT_PORT:+"$CLIENT_PORT"}; do
  is_uint "$p" && [ "$p" -le 65535 ] || die "ports must be integers in 0..65535, got '$p'"
done

# The temp dir: absolute, private, short (Ray puts unix sockets under it; their paths are limited to ~107 bytes).
case "$TMPD" in /*) ;; *) TMPD=$(pwd)/$TMPD ;; esac
TMPD=${TMPD%/}
case "$TMPD" in
  ""|/|/tmp|/tmp/ray|/tmp/ray/*) die "refusing temp dir '$TMPD': use a private one (e.g. /tmp/rma3c-ray-\$UID)" ;;
esac
[ ${#TMPD} -le 60 ] || die "temp dir '$TMPD' is too long (${#TMPD} > 60 chars; Ray's socket paths would overflow)"
# DIR is ours: made here (or an empty one adopted, kept by --purge), or marked by an earlier start. A directory
# with someone else's files is refused: stop-local.sh --purge would delete them.
marker=$TMPD/.rma3c-ray-cluster
if [ -e "$TMPD" ] || [ -L "$TMPD" ]; then
  [ -d "$TMPD" ] && [ ! -L "$TMPD" ] || die "temp dir '$TMPD' exists and is not a directory"
  if [ ! -f "$marker" ]; then
    [ -z "$(ls -A "$TMPD" 2>/dev/null)" ] ||
      die "temp dir '$TMPD' exists, is not empty and was not made by start-local.sh: give a new or empty one"
    made=adopted  # empty: --purge empties it and leaves the directory
  fi
else
  (umask 077 && mkdir -p "$TMPD") || die "cannot create temp dir '$TMPD'"
  made=created
fi
chmod 700 "$TMPD"
# the marker stop-local.sh requires before it stops or deletes anything under DIR
if [ ! -f "$marker" ]; then
  { echo "rma3c-ray local cluster dir, made by cluster/start-local.sh on $(date -u +%FT%TZ)"; echo "dir: $made"; } \
    > "$marker"
fi

if [ -z "${RAY:-}" ]; then
  if [ -x "$repo/.venv/bin/ray" ]; then RAY=$repo/.venv/bin/ray; else RAY=$(command -v ray || true); fi
fi
[ -n "$RAY" ] && [ -x "$RAY" ] || die "no ray executable (install the project: bash .ci/setup)"

# The Ray dashboard needs ray[default] (aiohttp_cors, ...), which ray[rllib] alone does not pull in.
if [ "$DASHBOARD" != false ]; then
  py=$(dirname "$RAY")/python
  [ -x "$py" ] || py=python3
  dash_err=$("$py" -c 'import ray._private.utils as u; print(u.get_dashboard_dependency_error() or "")' 2>/dev/null || echo "cannot import ray")
  if [ -n "$dash_err" ]; then
    [ "$DASHBOARD" = true ] && die "the Ray dashboard needs ray[default] ($dash_err): pip install 'ray[default]==2.60.0'"
    echo "note: no Ray dashboard ($dash_err; pip install 'ray[default]==2.60.0' to get it)"
    DASHBOARD=false
  else
    DASHBOARD=true
  fi
fi

if [ -f "$TMPD/cluster.env" ]; then  # running, or stale (killed without stop-local.sh)?
  if [ -f "$TMPD/pids" ]; then
    while read -r pid; do
      [ -n "$pid" ] && [ -r "/proc/$pid/cmdline" ] || continue
      if tr '\0' '\n' < "/proc/$pid/cmdline" 2>/dev/null | grep -qF -- "$TMPD/"; then
        die "a cluster is already running in $TMPD (pid $pid); stop it first: cluster/stop-local.sh --temp-dir $TMPD"
      fi
    done < "$TMPD/pids"
  fi
  rm -f "$TMPD/cluster.env" "$TMPD/pids"
fi

# Token authentication: on, with a token every node and driver of this cluster can read.
export RAY_AUTH_MODE=token
if [ -n "${RAY_AUTH_TOKEN:-}" ]; then
  token_note="RAY_AUTH_TOKEN from your environment"
  unset RAY_AUTH_TOKEN_PATH
else
  if [ -z "${RAY_AUTH_TOKEN_PATH:-}" ]; then
    export RAY_AUTH_TOKEN_PATH=$TMPD/auth_token
    if [ ! -s "$RAY_AUTH_TOKEN_PATH" ]; then
      (umask 077 && od -An -tx1 -N32 /dev/urandom | tr -d ' \n' > "$RAY_AUTH_TOKEN_PATH")
    fi
  fi
  [ -r "$RAY_AUTH_TOKEN_PATH" ] || die "RAY_AUTH_TOKEN_PATH=$RAY_AUTH_TOKEN_PATH is not readable"
  token_note="token file $RAY_AUTH_TOKEN_PATH"
fi

# What this script starts, by PID: the processes pointing into DIR that were not there before (Ray's daemons
# detach from `ray start`, so they are found by their --temp-dir argument), appended after each `ray start`;
# cleanup and stop-local.sh act on those and their descendants only.
self_and_parents=" $$ "
p=$$
while [ "$p" -gt 1 ] 2>/dev/null; do
  p=$(awk '{print $4}' "/proc/$p/stat" 2>/dev/null || echo 1)
  self_and_parents="$self_and_parents$p "
done
pointing_into_dir() {
  local d pid a args
  for d in /proc/[0-9]*; do
    pid=${d#/proc/}
    case "$self_and_parents" in *" $pid "*) continue ;; esac
    mapfile -d '' args < "$d/cmdline" 2>/dev/null || continue
    case " ${args[*]} " in *start-local.sh*|*stop-local.sh*) continue ;; esac
    for a in "${args[@]}"; do
      case "$a" in *"=$TMPD/"*|"$TMPD/"*) echo "$pid"; break ;; esac
    done
  done
}
before=" $(pointing_into_dir | tr '\n' ' ') "
: > "$TMPD/pids"
record_started() {
  local pid
  for pid in $(pointing_into_dir); do
    case "$before" in *" $pid "*) continue ;; esac
    grep -qx "$pid" "$TMPD/pids" 2>/dev/null || echo "$pid" >> "$TMPD/pids"
  done
}

common=(--temp-dir "$TMPD" --num-cpus "$CPUS" --num-gpus 0 --dashboard-agent-listen-port 0 --disable-usage-stats)
if [ -n "$NODE_IP" ]; then common+=(--node-ip-address "$NODE_IP"); fi
log=$TMPD/start-local.log
: > "$log"

started_ok=0
cleanup_on_error() {
  if [ "$started_ok" != 1 ]; then
    echo "start-local.sh: start failed; stopping what was started (log: $log)" >&2
    tail -n 15 "$log" >&2 || true
    record_started
    RMA3C_RAY_TMP=$TMPD bash "$here/stop-local.sh" --temp-dir "$TMPD" >/dev/null 2>&1 || true
  fi
}
trap cleanup_on_error EXIT

echo "starting Ray head ($CPUS CPU) in $TMPD ..."
# the dashboard process runs even without ray[default] (Ray's job/state API): keep it on 127.0.0.1 too
head_args=(--head --port "$PORT" --dashboard-host 127.0.0.1 --dashboard-port "$DASH_PORT")
if [ -n "$CLIENT_PORT" ]; then head_args+=(--ray-client-server-port "$CLIENT_PORT"); fi
if [ "$DASHBOARD" = true ]; then
  head_args+=(--include-dashboard true)
else
  head_args+=(--include-dashboard false)
fi
"$RAY" start "${head_args[@]}" "${common[@]}" >> "$log" 2>&1 || die "ray start --head failed"
record_started

ADDR=""
if [ -s "$TMPD/ray_current_cluster" ]; then ADDR=$(head -n 1 "$TMPD/ray_current_cluster" | tr -d ' \n'); fi
if [ -z "$ADDR" ]; then
  [ "$PORT" != 0 ] || die "head started but its address is unknown (no $TMPD/ray_current_cluster)"
  ADDR=$(awk '/ray start --address=/{gsub(/.*--address=.|.$/, ""); print; exit}' "$log")
  [ -n "$ADDR" ] || die "head started but its address is unknown (see $log)"
fi

i=1
while [ "$i" -le "$WORKERS" ]; do
  echo "starting Ray worker node $i/$WORKERS ($CPUS CPU) ..."
  "$RAY" start --address "$ADDR" "${common[@]}" >> "$log" 2>&1 || die "ray start (worker $i) failed"
  record_started
  i=$((i + 1))
done

record_started

{
  echo "# source this file to talk to the local Ray cluster started by cluster/start-local.sh"
  echo "export RAY_ADDRESS=$ADDR"
  echo "export RAY_AUTH_MODE=token"
  if [ -n "${RAY_AUTH_TOKEN_PATH:-}" ]; then echo "export RAY_AUTH_TOKEN_PATH=$RAY_AUTH_TOKEN_PATH"; fi
  if [ "$DASHBOARD" = true ]; then echo "RMA3C_RAY_DASHBOARD=http://127.0.0.1:$DASH_PORT"; fi
  echo "RMA3C_RAY_TMP=$TMPD"
} > "$TMPD/cluster.env"
chmod 600 "$TMPD/cluster.env"
started_ok=1

nodes=$((WORKERS + 1))
echo "Ray cluster up: $nodes nodes x $CPUS CPU, address $ADDR (temp dir $TMPD, token auth on: $token_note)"
if [ "$DASHBOARD" = true ]; then echo "Ray dashboard: http://127.0.0.1:$DASH_PORT (bound to 127.0.0.1 only)"; fi
echo
echo "use it (drivers need the token too, hence the source):"
echo "  source $TMPD/cluster.env"
echo "  rma3c-ray sweep sweeps/smoke.yaml --address $ADDR"
echo "stop it:"
echo "  cluster/stop-local.sh --temp-dir $TMPD"
