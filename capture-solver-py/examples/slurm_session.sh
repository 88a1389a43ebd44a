#!/usr/bin/env bash
# A session's takes as a Slurm job array of `capture-solver process` runs, from the same
# session.toml that `python -m capture_solver.batch` reads; no Dask or Ray needed on the
# cluster, only the capture-solver binary.
#
#   python -m capture_solver.batch SESSION --out OUT --print-commands > OUT.takes.sh
#   sbatch --array=1-$(wc -l < OUT.takes.sh) capture-solver-py/examples/slurm_session.sh OUT.takes.sh
#
# Each line of OUT.takes.sh processes one take into a temporary folder and renames it to
# OUT/<take> when complete, and does nothing when OUT/<take> exists: a resubmitted array
# (or `--array=` of the failed indices) redoes only what is missing. Without Slurm, the
# same file is the serial loop: `bash OUT.takes.sh` (or `xargs -P 2 -I{} sh -c {} < OUT.takes.sh`
# for two at a time).
#SBATCH --job-name=capture-solver
#SBATCH --cpus-per-task=2
#SBATCH --mem=4G
#SBATCH --time=01:00:00
#SBATCH --output=capture-solver-%A_%a.log
set -euo pipefail
commands="${1:?usage: sbatch --array=1-N slurm_session.sh TAKES.sh}"
index="${SLURM_ARRAY_TASK_ID:?run through sbatch --array (or set SLURM_ARRAY_TASK_ID=1..N)}"
line="$(sed -n "${index}p" "$commands")"
if [ -z "$line" ]; then
  echo "no take at line $index of $commands" >&2
  exit 1
fi
exec sh -c "$line"
