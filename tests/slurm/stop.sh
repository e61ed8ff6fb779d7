#!/usr/bin/env bash
# Stops the single-node SLURM of start.sh: its jobs, slurmd and slurmctld (by their pid files).
DIR=${SLURM_TEST_DIR:-/tmp/brake-squeal-slurm}
[ -f "$DIR/slurm.conf" ] || exit 0
scancel --full -u "$(id -un)" 2>/dev/null || true
for d in slurmd slurmctld; do
  if [ -f "$DIR/$d.pid" ]; then
    pid=$(cat "$DIR/$d.pid")
    kill "$pid" 2>/dev/null || true
    for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
  fi
done
exit 0
