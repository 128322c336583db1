#!/usr/bin/env bash
# Stop the local Ray cluster that cluster/start-local.sh started under a private temp dir.
#
#   cluster/stop-local.sh [--temp-dir DIR] [--purge]      (DIR defaults to RMA3C_RAY_TMP, else /tmp/rma3c-ray-$UID)
#
# Deliberately NOT `ray stop`: that kills every Ray process on the machine (other users' clusters, other
# projects' `ray.init()` sessions). This script stops only the processes start-local.sh started: the PIDs it
# recorded (DIR/pids; one whose command line no longer points into DIR is a recycled PID and left alone) and
# their descendants (Ray's workers, as the raylets' children). SIGTERM in Ray's order (raylets, the rest, the
# GCS), SIGKILL for what is left after 8 s. --purge also deletes DIR (a DIR that existed empty before the start
# is emptied and kept). It acts only on a DIR that start-local.sh made (its marker file DIR/.rma3c-ray-cluster):
# any other directory is refused, so a mistyped --temp-dir (/usr, a home directory) can neither kill the
# processes using it nor be deleted.
set -euo pipefail

TMPD=${RMA3C_RAY_TMP:-/tmp/rma3c-ray-$(id -u)}
PURGE=0
die() { echo "stop-local.sh: error: $*" >&2; exit 2; }
while [ $# -gt 0 ]; do
  case "$1" in
    --temp-dir) [ $# -ge 2 ] && [ -n "$2" ] || die "--temp-dir needs a value"; TMPD=$2; shift 2 ;;
    --temp-dir=*) TMPD=${1#*=}; shift ;;
    --purge) PURGE=1; shift ;;
    -h|--help) awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; exit 0 ;;
    *) die "unknown argument $1 (see --help)" ;;
  esac
done
case "$TMPD" in /*) ;; *) TMPD=$(pwd)/$TMPD ;; esac
TMPD=${TMPD%/}
case "$TMPD" in
  ""|/|/tmp|/tmp/ray|/tmp/ray/*) die "refusing temp dir '$TMPD' (not a private cluster dir)" ;;
esac
[ -d "$TMPD" ] && [ ! -L "$TMPD" ] && [ -f "$TMPD/.rma3c-ray-cluster" ] ||
  die "refusing temp dir '$TMPD': cluster/start-local.sh did not make it (no $TMPD/.rma3c-ray-cluster)"

# This shell and its ancestors may carry DIR on their command line (e.g. `bash stop-local.sh --temp-dir=DIR`).
self_and_parents=" $$ "
p=$$
while [ "$p" -gt 1 ] 2>/dev/null; do
  p=$(awk '{print $4}' "/proc/$p/stat" 2>/dev/null || echo 1)
  self_and_parents="$self_and_parents$p "
done

points_into_dir() {  # pid -> 0 if one of its arguments is a path inside DIR (DIR/... or --x=DIR/...)
  local a args
  mapfile -d '' args < "/proc/$1/cmdline" 2>/dev/null || return 1
  for a in "${args[@]}"; do  # never this script or start-local.sh (their subshells carry DIR too)
    case "$a" in *start-local.sh|*stop-local.sh) return 1 ;; esac
  done
  for a in "${args[@]}"; do
    case "$a" in *"=$TMPD/"*|"$TMPD/"*) return 0 ;; esac
  done
  return 1
}

alive() {  # pid -> 0 while it runs (a zombie has exited)
  local s
  s=$(cat "/proc/$1/stat" 2>/dev/null) || return 1
  s=${s##*) }
  [ "${s%% *}" != Z ]
}

comm_of() { cat "/proc/$1/comm" 2>/dev/null || true; }

cluster_pids() {  # the processes recorded at start (still pointing into DIR) and all their descendants
  local d pid s ppid roots=" " out=" " changed=1
  declare -A parent=()
  for d in /proc/[0-9]*; do
    pid=${d#/proc/}
    s=$(cat "$d/stat" 2>/dev/null) || continue
    s=${s##*) }; s=${s#* }; ppid=${s%% *}
    parent[$pid]=$ppid
  done
  if [ -f "$TMPD/pids" ]; then  # recorded at start; a recycled pid no longer points into DIR
    while read -r pid; do
      [ -n "$pid" ] && [ -d "/proc/$pid" ] && points_into_dir "$pid" && roots="$roots$pid "
    done < "$TMPD/pids"
  fi
  out=$roots
  # Ray's workers rename themselves (ray::IDLE, ray::f): found as descendants of the raylets
  while [ "$changed" = 1 ]; do
    changed=0
    for pid in "${!parent[@]}"; do
      case "$out" in *" $pid "*) continue ;; esac
      case "$self_and_parents" in *" $pid "*) continue ;; esac
      case "$out" in *" ${parent[$pid]} "*) out="$out$pid "; changed=1 ;; esac
    done
  done
  for pid in $out; do alive "$pid" && echo "$pid"; done | sort -un
  return 0
}

stop_phase() {  # SIGTERM the given pids, wait up to 8 s, SIGKILL what is left
  local pid left i
  [ $# -gt 0 ] || return 0
  kill -TERM "$@" 2>/dev/null || true
  for i in $(seq 40); do
    left=""
    for pid in "$@"; do alive "$pid" && left="$left $pid"; done
    [ -z "$left" ] && return 0
    sleep 0.2
  done
  # shellcheck disable=SC2086
  kill -KILL $left 2>/dev/null || true
}

all=$(cluster_pids | tr '\n' ' ')
if [ -z "${all// /}" ]; then
  echo "no Ray processes of $TMPD are running"
else
  echo "stopping $(echo $all | wc -w) Ray processes of $TMPD ..."
  # Ray's own order (ray stop): raylets (their workers go with them) first, the GCS last. All at once, the
  # GCS, raylets and autoscaler monitor each wait on another and hang in their shutdown.
  raylets=() gcs=() rest=()
  for pid in $all; do
    case "$(comm_of "$pid")" in
      raylet) raylets+=("$pid") ;;
      gcs_server) gcs+=("$pid") ;;
      *) rest+=("$pid") ;;
    esac
  done
  stop_phase "${raylets[@]}"
  stop_phase "${rest[@]}"
  stop_phase "${gcs[@]}"
  late=$(cluster_pids | tr '\n' ' ')  # a worker forked while we were stopping
  if [ -n "${late// /}" ]; then
    # shellcheck disable=SC2086
    stop_phase $late
  fi
  for _ in $(seq 25); do  # SIGKILLed processes take a moment to go
    left=$(cluster_pids | tr '\n' ' ')
    [ -z "${left// /}" ] && break
    sleep 0.2
  done
  [ -z "${left// /}" ] || die "processes still running after SIGKILL: $left"
  echo "stopped"
fi
rm -f "$TMPD/cluster.env" "$TMPD/pids"
if [ "$PURGE" = 1 ] && [ -d "$TMPD" ]; then
  if grep -qx "dir: adopted" "$TMPD/.rma3c-ray-cluster" 2>/dev/null; then
    find "$TMPD" -mindepth 1 -maxdepth 1 -exec rm -rf -- {} +  # it was empty before the start: emptied, kept
    echo "emptied $TMPD"
  else
    rm -rf -- "$TMPD"
    echo "removed $TMPD"
  fi
fi
