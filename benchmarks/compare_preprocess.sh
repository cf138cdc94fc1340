#!/usr/bin/env bash
# Preprocessing end to end, this checkout against an older revision, side by side.
#
#   bash benchmarks/compare_preprocess.sh REV [PAIRS]    (PAIRS defaults to 5)
#
# Checks REV out in a temporary worktree beside a link to ../shared, then runs the two
# checkouts' benchmarks/bench_preprocess.py alternately on one core (taskset -c 0), PAIRS
# times, with the active Python. Prints each pair's "preprocess() end to end" medians and
# their ratio, then the median ratio: this machine's speed drifts by a third within an hour,
# so only figures taken side by side compare. REV must have bench_preprocess.py (the issue
# 14 baseline is 7c9c09b).
set -euo pipefail
rev=${1:?usage: compare_preprocess.sh REV [PAIRS]}
pairs=${2:-5}
root=$(git rev-parse --show-toplevel)
shared=$(cd "$root/../shared" && pwd)
tmp=$(mktemp -d)
cleanup() {
    git -C "$root" worktree remove --force "$tmp/old" 2>/dev/null || true
    rm -rf "$tmp"
}
trap cleanup EXIT
git -C "$root" worktree add --detach --quiet "$tmp/old" "$rev"
ln -s "$shared" "$tmp/shared"

end_to_end() {  # the first figure of the "end to end" line of a checkout's benchmark
    (cd "$1" && PYTHONPATH="$1" taskset -c 0 python benchmarks/bench_preprocess.py --repeats 7 \
        | sed -n 's/.*preprocess() end to end *\([0-9.]*\) ms.*/\1/p')
}

ratios=()
for i in $(seq 1 "$pairs"); do
    old=$(end_to_end "$tmp/old")
    new=$(end_to_end "$root")
    ratio=$(python -c "print(f'{$new / $old:.3f}')")
    ratios+=("$ratio")
    echo "pair $i: $rev ${old} ms, this checkout ${new} ms, ratio $ratio"
done
python -c "import statistics, sys; print('median ratio', statistics.median(map(float, sys.argv[1:])))" "${ratios[@]}"
