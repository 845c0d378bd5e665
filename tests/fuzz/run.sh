#!/usr/bin/env bash
# Fuzzes the scenario parser (target `scenario`) for SECONDS seconds (default 60), one process.
# Installs cargo-fuzz if missing and writes the seed corpus at run time (corpus/ is not
# committed): config/*.toml as they are, small variants of them that the target also
# simulates, and the malformed files of tests/bad_input/.
# Usage: tests/fuzz/run.sh [SECONDS] [extra libFuzzer flags...]
set -euo pipefail

seconds="${1:-60}"
shift || true
fuzz_dir="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$fuzz_dir/../.." && pwd)"
corpus="$fuzz_dir/corpus/scenario"

if ! cargo fuzz --version >/dev/null 2>&1; then
    cargo install cargo-fuzz
fi

# Start from the main build's lock so the fuzzed library uses the same dependency versions.
if [ ! -f "$fuzz_dir/Cargo.lock" ]; then
    cp "$repo/Cargo.lock" "$fuzz_dir/Cargo.lock"
fi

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
for f in "$repo"/tests/bad_input/*.toml; do
    cp "$f" "$corpus/bad_$(basename "$f")"
done

cd "$repo"
# -a: overflow checks and debug assertions, so arithmetic overflow on odd values is a crash.
RUSTC_BOOTSTRAP=1 cargo fuzz run scenario --fuzz-dir tests/fuzz -a "$corpus" -- \
    -max_total_time="$seconds" -dict="$fuzz_dir/scenario.dict" \
    -max_len=4096 -timeout=10 "$@"
