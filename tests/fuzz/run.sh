#!/usr/bin/env bash
# Fuzzes the scenario parser and simulator (target `scenario`) and the campaign parser and run
# planner (target `campaign`) for SECONDS seconds each (default 60), one process at a time.
# Installs cargo-fuzz if missing and writes the seed corpora at run time (corpus/ is not
# committed): for `scenario` config/*.toml as they are, small variants of them that the
# target also simulates, and the malformed files of tests/bad_input/; for `campaign` the
# campaign files of config/, small campaigns over config/'s scenarios and
# tests/bad_input/campaign/.
# Usage: tests/fuzz/run.sh [scenario|campaign|all] [SECONDS] [extra libFuzzer flags...]
#        tests/fuzz/run.sh SECONDS [extra flags...]      (both targets)
set -euo pipefail

targets="all"
case "${1:-}" in
scenario | campaign | all)
    targets="$1"
    shift
    ;;
esac
seconds="${1:-60}"
shift || true
[ "$targets" = all ] && targets="scenario campaign"
fuzz_dir="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$fuzz_dir/../.." && pwd)"

if ! cargo fuzz --version >/dev/null 2>&1; then
    cargo install cargo-fuzz
fi

# Start from the main build's lock so the fuzzed library uses the same dependency versions.
if [ ! -f "$fuzz_dir/Cargo.lock" ]; then
    cp "$repo/Cargo.lock" "$fuzz_dir/Cargo.lock"
fi

seed_scenario() {
    local corpus="$fuzz_dir/corpus/scenario"
    mkdir -p "$corpus"
    for f in "$repo"/config/*.toml; do
        name="$(basename "$f" .toml)"
        cp "$f" "$corpus/seed_$name.toml"
        # Small enough for the target to simulate: 3 followers, 0.5 s, default positions.
        sed -e 's/^duration = .*/duration = 0.5/' \
            -e 's/^followers = .*/followers = 3/' \
            -e '/^initial_positions = /d' \
            -e 's/^windows = .*/windows = [[0.1, 0.3]]/' \
            "$f" >"$corpus/seed_small_$name.toml"
    done
    cat >"$corpus/seed_small_custom.toml" <<'TOML'
[scenario]
duration = 0.2
control_dt = 0.01
plant_dt = 0.005
v2v_dt = 0.02
stale_after = 2
[vehicle]
taus = [0.5, 0.6]
C = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
u_min = -5.0
u_max = 3.0
length = 4.0
[platoon]
followers = 2
gap = 8.0
initial_speeds = [10.0, 11.0]
topology = "custom"
adjacency = [[0.0, 0.5], [1.0, 0.0]]
pinning = [1.0, 0.0]
[leader]
initial_position = 2.0
initial_accel = 0.5
profile = [{ t = 0.1, accel = -1.0 }]
[gains]
G = [[1.0, 0.0], [0.0, 1.0], [0.5, 0.5]]
[controller]
strategy = "predict"
reweight = false
radar_range = 50.0
initial_estimation_error = [0.1, 0.0, 0.0]
[noise]
seed = 7
sensor_std = 0.01
radar_std = 0.02
[attack]
windows = [[0.0, 0.05], [0.1, 0.15]]
targets = [[0, 1], [1, 2]]
[emulator]
on_vehicle_loss = "hold"
brake_decel = 2.0
peer_timeout = 1.0
TOML
    cat >"$corpus/seed_small_random.toml" <<'TOML'
[scenario]
duration = 2.0
[platoon]
followers = 4
gap = 10.0
topology = "tplf"
[attack]
generator = "random"
frequency = 2.0
fraction = 0.5
bernoulli = 0.1
TOML
    for f in "$repo"/tests/bad_input/*.toml; do
        cp "$f" "$corpus/bad_$(basename "$f")"
    done
}

seed_campaign() {
    local corpus="$fuzz_dir/corpus/campaign"
    mkdir -p "$corpus"
    for f in "$repo"/config/campaign_*.toml; do
        cp "$f" "$corpus/seed_$(basename "$f")"
    done
    cat >"$corpus/seed_small_grid.toml" <<'TOML'
base = "thesis_case2.toml"
[campaign]
name = "small"
repeats = 2
seed = 5
[outcome]
window = 2.0
frequency_bins = 4
fraction_bins = 4
[set.scenario]
duration = 20.0
[set.attack]
windows = []
generator = "random"
[[axis]]
key = "controller.strategy"
values = ["zero", "observer"]
[[axis]]
key = "attack.fraction"
values = [0.2, 0.6, 1.5]
[[axis]]
key = "attack.frequency"
from = 0.1
to = 0.5
steps = 3
[[axis]]
key = "noise.seed"
from = 0
to = 10
step = 2
TOML
    cat >"$corpus/seed_small_window.toml" <<'TOML'
base = "thesis_case1.toml"
[campaign]
seed_keys = ["attack.seed"]
[[axis]]
key = "attack.windows[1][1]"
from = 20.0
to = 60.0
step = 0.5
TOML
    cat >"$corpus/seed_small_random.toml" <<'TOML'
base = "thesis_no_attack.toml"
[campaign]
sample = "random"
samples = 50
repeats = 3
[[axis]]
key = "platoon.gap"
from = 1.0
to = 20.0
[[axis]]
key = "noise.seed"
from = -5
to = 9223372036854775807
TOML
    for f in "$repo"/tests/bad_input/campaign/*.toml; do
        cp "$f" "$corpus/bad_$(basename "$f")"
    done
}

cd "$repo"
for target in $targets; do
    "seed_$target"
    # -a: overflow checks and debug assertions, so arithmetic overflow on odd values is a
    # crash. -timeout: an input (parse, plan or simulation) taking over 10 s is a finding.
    # stdin from /dev/null: nothing a fuzzed input names can wait on the terminal.
    RUSTC_BOOTSTRAP=1 cargo fuzz run "$target" --fuzz-dir tests/fuzz -a \
        "$fuzz_dir/corpus/$target" -- \
        -max_total_time="$seconds" -dict="$fuzz_dir/$target.dict" \
        -max_len=4096 -timeout=10 -rss_limit_mb=2048 "$@" </dev/null
done
